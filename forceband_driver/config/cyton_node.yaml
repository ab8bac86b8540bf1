# cyton_node: OpenBCI Cyton over its USB dongle (115200 baud). Raw microvolts on /forceband/emg.
cyton_node:
  ros__parameters:
    port: /dev/ttyUSB0          # the dongle; `forceband emulate cyton --link PATH` gives an emulated one
    baudrate: 115200
    gain: 24                    # ADS1299 gain: 1, 2, 4, 6, 8, 12 or 24
    daisy: false                # true: Daisy fitted, 16 channels at 125 Hz
    channel_names: [""]         # [""] = anatomical layout EPB, ED, EPL, EI, FDP, FDS, FCR, FPL (+ CH9..CH16)
    block_size: 10              # samples per EmgSamples message (40 ms at 250 Hz)
    autostart: true             # configure + activate at start-up
    retry_s: 1.0                # reconnect period after a fault
    stall_timeout_s: 2.0        # silence while streaming that counts as a fault
