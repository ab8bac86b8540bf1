"""The serial conversation with a Cyton and the decoding of what it streams (no ROS)."""
import collections
import re
import threading
import time

import numpy as np

from forceband_driver.clock import NS_PER_S
from forceband_driver.cyton import protocol
from forceband_driver.schema import SAMPLE_RATE_HZ
from forceband_driver.serial_link import DeviceError, DeviceSession, read_reply
from forceband_driver.stream import DeviceStream

BANNER_TIMEOUT_S = 6.0
REPLY_TIMEOUT_S = 2.0
PACKET_PERIOD_NS = int(NS_PER_S / SAMPLE_RATE_HZ)


class CytonSession(DeviceSession):
    """Soft reset, defaults, per-channel gain, register check, then 33-byte packets -> stamped
    microvolt runs handed to `on_runs(list[SampleRun])` from the reader thread."""

    def __init__(self, gain: int, daisy: bool, on_runs):
        protocol.microvolts_per_count(gain)
        self.gain = int(gain)
        self.daisy = bool(daisy)
        self.num_channels = 2 * protocol.CHANNELS_PER_BOARD if daisy else protocol.CHANNELS_PER_BOARD
        self.sample_rate = SAMPLE_RATE_HZ / 2 if daisy else SAMPLE_RATE_HZ
        self.parser = protocol.PacketParser()
        self.pairer = protocol.DaisyPairer()
        self.stream = DeviceStream(self.sample_rate,
                                   protocol.COUNTER_MODULUS // 2 if daisy else protocol.COUNTER_MODULUS)
        self._on_runs = on_runs
        self._recent_counts = collections.deque(maxlen=int(self.sample_rate))
        self._recent_lock = threading.Lock()

    def handshake(self, port) -> str:
        port.write(protocol.STOP_STREAMING)
        time.sleep(0.05)
        port.reset_input_buffer()
        port.write(protocol.SOFT_RESET)
        try:
            banner = read_reply(port, protocol.END_OF_REPLY, BANNER_TIMEOUT_S).decode("ascii", "replace")
        except DeviceError as error:
            raise DeviceError(f"the Cyton did not answer the soft reset 'v' ({error}); is this the "
                              "OpenBCI dongle's port, is the board on and the dongle switch on GPIO6?") from None
        if "OpenBCI" not in banner:
            raise DeviceError(f"unexpected soft-reset banner {banner[:80]!r}: not a Cyton")
        has_daisy = protocol.BANNER_DAISY_MARKER in banner
        if self.daisy and not has_daisy:
            raise DeviceError("daisy:=true but the board reports no Daisy module; set daisy:=false "
                              "or fit the Daisy")
        self._command(port, protocol.DEFAULTS, "default settings 'd'")
        for channel in range(1, self.num_channels + 1):
            reply = self._command(port, protocol.channel_settings_command(channel, self.gain),
                                  f"channel {channel} settings")
            if "Success" not in reply:
                raise DeviceError(f"channel {channel} settings rejected: {reply.strip()!r}")
        self._verify_gains(self._command(port, protocol.REGISTER_DUMP, "register dump '?'"))
        firmware = re.search(r"Firmware: (\S+)", banner)
        return (f"Cyton{' + Daisy' if has_daisy else ''} ({firmware.group(1) if firmware else 'firmware ?'}, "
                f"{self.num_channels} ch, gain {self.gain})")

    @staticmethod
    def _command(port, command: bytes, what: str) -> str:
        port.write(command)
        reply = read_reply(port, protocol.END_OF_REPLY, REPLY_TIMEOUT_S).decode("ascii", "replace")
        if reply.lstrip().startswith("Failure"):
            raise DeviceError(f"the Cyton refused {what}: {reply.strip()!r}")
        return reply

    def _verify_gains(self, dump: str):
        """CHnSET bits 6:4 must hold the gain code we set (catches a board that ignored 'x')."""
        expected = protocol.GAIN_CODES[self.gain]
        for match in re.finditer(r"CH(\d+)SET, [0-9A-F]{2}, ([0-9A-F]{2})", dump):
            value = int(match.group(2), 16)
            if (value >> 4) & 0x7 != expected:
                raise DeviceError(f"channel {match.group(1)} reports gain code {(value >> 4) & 7}, "
                                  f"expected {expected} after 'x...X'")

    def start(self, port):
        self.parser.reset()
        self.pairer.reset()
        port.write(protocol.START_STREAMING)

    def stop(self, port):
        port.write(protocol.STOP_STREAMING)

    def reconnected(self):
        self.stream.reconnected()

    def feed(self, data: bytes, arrival_ns: int):
        packets = self.parser.feed(data)
        if not len(packets):
            return
        counters = packets[:, 1].astype(np.int64)
        counts = protocol.decode_channels(packets)
        if self.daisy:
            counters, counts = self.pairer.pair(counters, counts)
            if not len(counters):
                return
            arrival_ns -= PACKET_PERIOD_NS      # a pair was sampled with its first (Daisy) packet
        with self._recent_lock:
            self._recent_counts.extend(counts)
        microvolts = protocol.counts_to_microvolts(counts, [self.gain] * self.num_channels)
        runs = self.stream.add(counters, microvolts, arrival_ns)
        self._on_runs(runs)

    def channel_health(self):
        """(railed, flat) boolean arrays over the last second of samples, or None if none."""
        with self._recent_lock:
            if not self._recent_counts:
                return None
            counts = np.stack(self._recent_counts)
        return protocol.railed_channels(counts), protocol.flat_channels(counts)
