"""The OpenBCI Cyton serial protocol (firmware v3), both directions, in one place.

Data packet, 33 bytes, 250 per second at 115200 baud:
    0      0xA0 start byte
    1      sample counter 0..255 (restarts at 0 when streaming starts)
    2..25  8 channels x 24-bit big-endian two's complement ADS1299 counts
    26..31 aux: in the standard mode three int16 big-endian accelerometer axes, non-zero only in
           every 10th packet (the LIS3DH runs at 25 Hz); 0 otherwise
    32     footer 0xC0..0xC6 (0xC0 = standard accelerometer aux)
Microvolts per count = 4.5 V / gain / (2^23 - 1) * 1e6 (the ADS1299 reference, as BrainFlow and
the OpenBCI GUI scale it). Accelerometer: 0.002 / 2^4 g per count.

Daisy (16 channels, OpenBCI docs appendix B): the Cyton still sends 250 packets/s but alternates
them: even counters carry the Daisy channels 9..16, the following odd counter the Cyton channels
1..8; one pair is one 16-channel sample, so the effective rate is 125 Hz.

Commands (single ASCII characters unless noted); text replies end with '$$$':
    v  soft reset, replies with the banner ("OpenBCI V3 8-16 channel ... $$$", "On Daisy" if fitted)
    d  default channel settings ("updating channel settings to default$$$")
    x<ch><pd><gain><input><bias><srb2><srb1>X  channel settings, ch '1'..'8' then 'QWERTYUI'
       for 9..16; reply "Success: Channel set for <n>$$$"
    ?  register dump ending with '$$$' (CHnSET bits 6:4 are the gain code)
    b  start streaming, s stop
"""
import numpy as np

PACKET_SIZE = 33
START_BYTE = 0xA0
FOOTER_MIN, FOOTER_MAX = 0xC0, 0xC6
FOOTER_STANDARD = 0xC0
COUNTER_MODULUS = 256
BAUD_RATE = 115200
END_OF_REPLY = b"$$$"
CHANNELS_PER_BOARD = 8
ACCEL_EVERY_N_PACKETS = 10

ADS1299_VREF_V = 4.5
FULL_SCALE_COUNTS = 2 ** 23 - 1
ACCEL_G_PER_COUNT = 0.002 / 2 ** 4
GAIN_CODES = {1: 0, 2: 1, 4: 2, 6: 3, 8: 4, 12: 5, 24: 6}
"""ADS1299 programmable gain -> the digit of the 'x...X' command and CHnSET bits 6:4."""
DEFAULT_GAIN = 24
CHANNEL_COMMAND_CHARS = "12345678QWERTYUI"
RAILED_FRACTION = 0.9
"""A channel is railed when |counts| exceeds 90 % of full scale (the OpenBCI GUI's threshold)."""

START_STREAMING, STOP_STREAMING, SOFT_RESET, DEFAULTS, REGISTER_DUMP = b"b", b"s", b"v", b"d", b"?"
BANNER_DAISY_MARKER = "On Daisy"


def microvolts_per_count(gain: int) -> float:
    """Scale of one ADS1299 count at a programmable gain."""
    if gain not in GAIN_CODES:
        raise ValueError(f"Cyton gain must be one of {sorted(GAIN_CODES)}, got {gain}")
    return ADS1299_VREF_V / gain / FULL_SCALE_COUNTS * 1e6


def counts_to_microvolts(counts: np.ndarray, gains) -> np.ndarray:
    """counts (n, C) int -> float32 microvolts with each column's gain."""
    scale = np.array([microvolts_per_count(g) for g in gains], dtype=np.float64)
    return (np.asarray(counts, dtype=np.float64) * scale).astype(np.float32)


def microvolts_to_counts(microvolts: np.ndarray, gains) -> np.ndarray:
    """The inverse, rounded and clipped to the 24-bit range as the ADC would saturate."""
    scale = np.array([microvolts_per_count(g) for g in gains], dtype=np.float64)
    counts = np.rint(np.asarray(microvolts, dtype=np.float64) / scale)
    return np.clip(counts, -FULL_SCALE_COUNTS - 1, FULL_SCALE_COUNTS).astype(np.int32)


def channel_settings_command(channel: int, gain: int, power_down: bool = False, input_type: int = 0,
                             bias: bool = True, srb2: bool = True, srb1: bool = False) -> bytes:
    """'x...X' for 1-based channel 1..16 (input type 0 = normal electrode input)."""
    if not 1 <= channel <= len(CHANNEL_COMMAND_CHARS):
        raise ValueError(f"Cyton channel must be 1..16, got {channel}")
    fields = [CHANNEL_COMMAND_CHARS[channel - 1], str(int(power_down)), str(GAIN_CODES[gain]),
              str(input_type), str(int(bias)), str(int(srb2)), str(int(srb1))]
    return ("x" + "".join(fields) + "X").encode("ascii")


def encode_packet(counter: int, counts: np.ndarray, accel_counts=None) -> bytes:
    """One 33-byte packet for 8 channel counts (and an optional accelerometer triple)."""
    values = np.asarray(counts, dtype=np.int64) & 0xFFFFFF
    channel_bytes = np.stack([(values >> 16) & 0xFF, (values >> 8) & 0xFF, values & 0xFF],
                             axis=-1).astype(np.uint8).tobytes()
    aux = (np.zeros(3, dtype=">i2") if accel_counts is None
           else np.asarray(accel_counts, dtype=np.int64).clip(-32768, 32767).astype(">i2"))
    return bytes([START_BYTE, counter % COUNTER_MODULUS]) + channel_bytes + aux.tobytes() + bytes([FOOTER_STANDARD])


def decode_channels(packets: np.ndarray) -> np.ndarray:
    """(n, 33) uint8 packets -> (n, 8) int32 counts (24-bit big-endian two's complement)."""
    raw = packets[:, 2:26].reshape(-1, CHANNELS_PER_BOARD, 3).astype(np.int32)
    values = (raw[..., 0] << 16) | (raw[..., 1] << 8) | raw[..., 2]
    return np.where(values >= 1 << 23, values - (1 << 24), values).astype(np.int32)


def decode_accel(packets: np.ndarray) -> np.ndarray:
    """(n, 33) packets -> (n, 3) int16 accelerometer counts (0 where the packet carries none)."""
    return packets[:, 26:32].copy().view(">i2").astype(np.int16).reshape(-1, 3)


class PacketParser:
    """Finds 33-byte packets in an arbitrary byte stream and resynchronises after garbage.

    A candidate is accepted when it starts with 0xA0, ends with a valid footer and is followed
    either by the next start byte or by the end of the data read so far; otherwise the parser
    slides one byte and searches again. Garbage and truncated packets are counted, never raised.
    """

    def __init__(self):
        self._buffer = bytearray()
        self.garbage_bytes = 0
        self.packets = 0

    def reset(self):
        self._buffer.clear()

    def feed(self, data: bytes) -> np.ndarray:
        """Returns the complete packets found so far as an (n, 33) uint8 array."""
        self._buffer += data
        buffer = self._buffer
        found = []
        position = 0
        end = len(buffer)
        while True:
            start = buffer.find(START_BYTE, position)
            if start < 0:
                self.garbage_bytes += end - position
                position = end
                break
            if end - start < PACKET_SIZE:
                self.garbage_bytes += start - position
                position = start
                break
            footer = buffer[start + PACKET_SIZE - 1]
            after = start + PACKET_SIZE
            if FOOTER_MIN <= footer <= FOOTER_MAX and (after == end or buffer[after] == START_BYTE):
                self.garbage_bytes += start - position
                found.append(bytes(buffer[start:after]))
                position = after
            else:
                self.garbage_bytes += start + 1 - position
                position = start + 1
        del buffer[:position]
        self.packets += len(found)
        if not found:
            return np.empty((0, PACKET_SIZE), dtype=np.uint8)
        return np.frombuffer(b"".join(found), dtype=np.uint8).reshape(-1, PACKET_SIZE)


class DaisyPairer:
    """Joins (even = Daisy channels 9..16, odd = Cyton channels 1..8) packets into 16-channel
    samples. A half without its partner (a dropped packet) is discarded and counted."""

    def __init__(self):
        self._daisy_half = None
        self.unpaired = 0

    def reset(self):
        self._daisy_half = None

    def pair(self, counters: np.ndarray, counts: np.ndarray):
        """counters (n,), counts (n, 8) -> (pair counters (m,) = odd counter // 2, counts (m, 16))."""
        pair_counters, rows = [], []
        for counter, values in zip(counters.tolist(), counts):
            if counter % 2 == 0:
                if self._daisy_half is not None:
                    self.unpaired += 1
                self._daisy_half = (counter, values)
                continue
            if self._daisy_half is not None and self._daisy_half[0] == counter - 1:
                pair_counters.append(counter // 2)
                rows.append(np.concatenate([values, self._daisy_half[1]]))
            else:
                self.unpaired += 1 + (self._daisy_half is not None)
            self._daisy_half = None
        if not rows:
            return np.empty(0, dtype=np.int64), np.empty((0, 2 * CHANNELS_PER_BOARD), dtype=np.int32)
        return np.asarray(pair_counters, dtype=np.int64), np.stack(rows)


def railed_channels(counts: np.ndarray) -> np.ndarray:
    """Boolean per column: more than half of the samples sit beyond 90 % of full scale."""
    near_rail = np.abs(counts) >= RAILED_FRACTION * FULL_SCALE_COUNTS
    return near_rail.mean(axis=0) > 0.5


def flat_channels(counts: np.ndarray) -> np.ndarray:
    """Boolean per column: the channel did not change at all (no electrode/lead-off, or powered
    down); a live electrode always shows at least a few counts of noise."""
    return np.ptp(counts, axis=0) == 0
