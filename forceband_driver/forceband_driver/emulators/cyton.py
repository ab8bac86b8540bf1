"""An OpenBCI Cyton (optionally with Daisy) on a pty, speaking the protocol of cyton/protocol.py
well enough for BrainFlow and for cyton_node."""
import dataclasses

import numpy as np

from forceband_driver.cyton import protocol
from forceband_driver.emulators.pty_device import PacedDevice
from forceband_driver.schema import SAMPLE_RATE_HZ

FIRMWARE = "v3.1.2"


@dataclasses.dataclass
class ChannelSetting:
    power_down: bool = False
    gain: int = protocol.DEFAULT_GAIN
    input_type: int = 0
    bias: bool = True
    srb2: bool = True
    srb1: bool = False

    def chnset(self) -> int:
        """The ADS1299 CHnSET register for this setting."""
        return (int(self.power_down) << 7) | (protocol.GAIN_CODES[self.gain] << 4) | (int(self.srb2) << 3) | self.input_type


class StackedSource:
    """Two subject streams side by side: Cyton channels 1..8 and Daisy channels 9..16."""

    def __init__(self, board, daisy):
        self._board, self._daisy = board, daisy

    def read(self, n):
        board, daisy = self._board.read(n), self._daisy.read(n)
        return dataclasses.replace(board, emg_uv=np.concatenate([board.emg_uv, daisy.emg_uv], axis=1),
                                   channel_names=tuple(board.channel_names) + tuple(daisy.channel_names))


class CytonEmulator(PacedDevice):
    """source: SubjectStream-like (read(n) -> SessionSignals with emg_uv (n, 8 or 16 if daisy)).
    lead_off_channels (1-based) read at the positive rail, as an ADS1299 input with its electrode off."""

    def __init__(self, link_path, source, daisy: bool = False, lead_off_channels=(), **kwargs):
        super().__init__(link_path, source, SAMPLE_RATE_HZ, name="cyton", **kwargs)
        self.daisy = daisy
        self.num_channels = 16 if daisy else 8
        if any(not 1 <= channel <= self.num_channels for channel in lead_off_channels):
            raise ValueError(f"lead-off channels must be 1..{self.num_channels}, got {list(lead_off_channels)}")
        self.lead_off = np.isin(np.arange(1, self.num_channels + 1), list(lead_off_channels))
        self.settings = [ChannelSetting() for _ in range(self.num_channels)]
        self._command_buffer = bytearray()
        self._counter = 0
        self._pair_sample = None

    def power_on(self):
        super().power_on()
        self.settings = [ChannelSetting() for _ in range(self.num_channels)]
        self._command_buffer.clear()

    def banner(self) -> bytes:
        lines = ["OpenBCI V3 8-16 channel", "On Board ADS1299 Device ID: 0x3E"]
        if self.daisy:
            lines.append("On Daisy ADS1299 Device ID: 0x3E")
        lines += ["LIS3DH Device ID: 0x33", f"Firmware: {FIRMWARE}", "$$$"]
        return "\n".join(lines).encode("ascii")

    def register_dump(self) -> bytes:
        lines = ["Board ADS Registers", "ADS_ID, 00, 3E, 0, 0, 1, 1, 1, 1, 1, 0",
                 "CONFIG1, 01, 96, 1, 0, 0, 1, 0, 1, 1, 0"]
        for board, offset in ((0, 0), (1, 8)) if self.daisy else ((0, 0),):
            if board:
                lines.append("Daisy ADS Registers")
            for n in range(8):
                value = self.settings[offset + n].chnset()
                bits = ", ".join(str((value >> b) & 1) for b in range(7, -1, -1))
                lines.append(f"CH{n + 1}SET, {0x05 + n:02X}, {value:02X}, {bits}")
        return ("\n".join(lines) + "\n$$$").encode("ascii")

    def handle_command(self, data: bytes):
        self._command_buffer += data
        while self._command_buffer:
            char = chr(self._command_buffer[0])
            if char == "x":
                if len(self._command_buffer) < 9:
                    return                              # wait for the rest of 'x.......X'
                command = self._command_buffer[:9].decode("ascii", "replace")
                del self._command_buffer[:9]
                self._channel_settings(command)
                continue
            del self._command_buffer[0]
            if char == "v":
                self.streaming = False
                self.reply(self.banner())
            elif char == "d":
                self.settings = [ChannelSetting() for _ in range(self.num_channels)]
                self.reply(b"updating channel settings to default$$$")
            elif char == "D":
                self.reply(b"060110$$$")
            elif char == "?":
                self.reply(self.register_dump())
            elif char == "b":
                self.streaming = True
                self._counter = 0
            elif char == "s":
                self.streaming = False

    def _channel_settings(self, command: str):
        fields = command[1:8]
        channel = protocol.CHANNEL_COMMAND_CHARS.find(fields[0]) + 1
        codes = {code: gain for gain, code in protocol.GAIN_CODES.items()}
        valid = (command[8] == "X" and 1 <= channel <= self.num_channels and fields[1:].isdigit()
                 and int(fields[2]) in codes and int(fields[3]) <= 7)
        if not valid:
            self.reply(f"Failure: invalid channel settings {command!r}$$$".encode("ascii", "replace"))
            return
        self.settings[channel - 1] = ChannelSetting(fields[1] == "1", codes[int(fields[2])], int(fields[3]),
                                                    fields[4] == "1", fields[5] == "1", fields[6] == "1")
        self.reply(f"Success: Channel set for {channel}$$$".encode("ascii"))

    def counts_for(self, signals, k: int) -> np.ndarray:
        """The ADC counts of subject row k for all channels, at their current gains."""
        counts = protocol.microvolts_to_counts(signals.emg_uv[k:k + 1], [s.gain for s in self.settings])[0]
        counts = np.where(self.lead_off, protocol.FULL_SCALE_COUNTS, counts)   # a floating input rails
        return np.where([s.power_down for s in self.settings], 0, counts)

    def packet(self, signals, k: int) -> bytes:
        counter = self._counter
        self._counter = (self._counter + 1) % protocol.COUNTER_MODULUS
        accel = None
        if counter % protocol.ACCEL_EVERY_N_PACKETS == 0:
            accel = np.rint(signals.accel_mps2[k] / 9.80665 / protocol.ACCEL_G_PER_COUNT)
        if not self.daisy:
            return protocol.encode_packet(counter, self.counts_for(signals, k), accel)
        if counter % 2 == 0:                            # the pair's sample is taken with the Daisy half
            self._pair_sample = self.counts_for(signals, k)
            return protocol.encode_packet(counter, self._pair_sample[8:], accel)
        return protocol.encode_packet(counter, self._pair_sample[:8], accel)
