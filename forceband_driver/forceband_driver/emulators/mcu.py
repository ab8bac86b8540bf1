"""The ForceBand IMU board and fingertip-FSR board on ptys (protocol: mcu/framing.py)."""
from forceband_driver.emulators.pty_device import PacedDevice
from forceband_driver.mcu import framing
from forceband_driver.schema import SAMPLE_RATE_HZ


class McuEmulator(PacedDevice):
    """Line commands in, binary frames out; subclasses say who they are and what a frame holds."""

    identity = ""
    payload_format = ""

    def __init__(self, link_path, source, **kwargs):
        super().__init__(link_path, source, SAMPLE_RATE_HZ, **kwargs)
        self._seq = 0
        self._line = bytearray()

    def power_on(self):
        super().power_on()
        self._line.clear()

    def handle_command(self, data: bytes):
        self._line += data
        while b"\n" in self._line:
            line, _, rest = bytes(self._line).partition(b"\n")
            self._line = bytearray(rest)
            command = line.strip()
            if command == b"?":
                self.reply(self.identity.encode("ascii") + b"\n")
            elif command == b"b":
                self._seq = 0
                self.streaming = True
            elif command == b"s":
                self.streaming = False

    def packet(self, signals, k: int) -> bytes:
        frame = framing.encode_frame(self._seq, self.payload_format, self.values(signals, k))
        self._seq = (self._seq + 1) % framing.SEQ_MODULUS
        return frame

    def values(self, signals, k: int):
        raise NotImplementedError


class ImuEmulator(McuEmulator):
    identity = (f"{framing.IMU_DEVICE} 1 rate={SAMPLE_RATE_HZ:g} accel_lsb_per_g={framing.ACCEL_LSB_PER_G:g} "
                f"gyro_lsb_per_dps={framing.GYRO_LSB_PER_DPS:g}")
    payload_format = framing.IMU_PAYLOAD

    def __init__(self, link_path, source, **kwargs):
        super().__init__(link_path, source, name="imu", **kwargs)

    def values(self, signals, k: int):
        return framing.imu_si_to_counts(signals.accel_mps2[k], signals.gyro_rads[k]).tolist()


class FsrEmulator(McuEmulator):
    identity = f"{framing.FSR_DEVICE} 1 rate={SAMPLE_RATE_HZ:g} adc_bits=12 sensors=5"
    payload_format = framing.FSR_PAYLOAD

    def __init__(self, link_path, source, calibration, **kwargs):
        super().__init__(link_path, source, name="fsr", **kwargs)
        self.calibration = calibration

    def values(self, signals, k: int):
        return self.calibration.to_adc(signals.force_n[k:k + 1])[0].clip(0, framing.ADC_MAX).tolist()
