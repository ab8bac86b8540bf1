# Fingertip FSR calibration: one piecewise-linear ADC -> newtons table per sensor (12-bit ADC,
# 10 kOhm divider). Measured by pressing each sensor on a load cell; the driver interpolates
# ADC -> N with it and the emulator uses the same table N -> ADC. Replace the rows when a
# sensor is swapped (its id is printed on the tail).
sensors:
  - id: FSR402-T01
    finger: thumb
    adc: [0, 46, 223, 424, 660, 917, 1138, 1498, 2007, 2482, 2857, 3177, 3390, 3565]
    newtons: [0.0, 0.15, 0.3, 0.6, 1.0, 1.5, 2.0, 3.0, 5.0, 8.0, 12.0, 18.0, 25.0, 35.0]
  - id: FSR402-I02
    finger: index
    adc: [0, 52, 251, 473, 731, 1007, 1241, 1616, 2133, 2600, 2960, 3262, 3459, 3619]
    newtons: [0.0, 0.15, 0.3, 0.6, 1.0, 1.5, 2.0, 3.0, 5.0, 8.0, 12.0, 18.0, 25.0, 35.0]
  - id: FSR402-M03
    finger: middle
    adc: [0, 49, 236, 447, 694, 960, 1187, 1555, 2068, 2540, 2908, 3219, 3424, 3592]
    newtons: [0.0, 0.15, 0.3, 0.6, 1.0, 1.5, 2.0, 3.0, 5.0, 8.0, 12.0, 18.0, 25.0, 35.0]
  - id: FSR402-R04
    finger: ring
    adc: [0, 43, 208, 396, 620, 865, 1078, 1428, 1932, 2409, 2792, 3123, 3346, 3530]
    newtons: [0.0, 0.15, 0.3, 0.6, 1.0, 1.5, 2.0, 3.0, 5.0, 8.0, 12.0, 18.0, 25.0, 35.0]
  - id: FSR402-P05
    finger: pinky
    adc: [0, 39, 192, 367, 577, 808, 1011, 1350, 1845, 2323, 2715, 3059, 3292, 3487]
    newtons: [0.0, 0.15, 0.3, 0.6, 1.0, 1.5, 2.0, 3.0, 5.0, 8.0, 12.0, 18.0, 25.0, 35.0]
