"""ForceBand microcontroller protocol, shared by the IMU board and the fingertip-FSR board.

Serial 115200 baud, 8N1. The host speaks in ASCII lines, the device answers in lines:
    "?\\n"  -> identity line, e.g. "FORCEBAND-IMU 1 rate=250 accel_lsb_per_g=4096 gyro_lsb_per_dps=32.8\\n"
    "b\\n"  -> start streaming (the sequence number restarts at 0), no reply
    "s\\n"  -> stop streaming, no reply
While streaming the device sends one binary frame per sample (little-endian):
    0x55 0xAA | seq uint16 | payload | checksum uint8
seq counts samples modulo 65536; checksum makes the byte sum of seq, payload and checksum
0 modulo 256 (so a corrupted or truncated frame is rejected). Payloads:
    IMU (12 bytes): accel x, y, z int16 at 4096 LSB/g (+-8 g), gyro x, y, z int16 at 32.8
                    LSB/(deg/s) (+-1000 deg/s), sensor axes = the band's frame
    FSR (10 bytes): five uint16 12-bit ADC counts (0..4095), thumb..pinky
"""
import struct

import numpy as np

SYNC = b"\x55\xAA"
SEQ_MODULUS = 1 << 16
BAUD_RATE = 115200
IDENTIFY, START, STOP = b"?\n", b"b\n", b"s\n"
HEADER_SIZE = len(SYNC) + 2
IMU_DEVICE, FSR_DEVICE = "FORCEBAND-IMU", "FORCEBAND-FSR"
IMU_PAYLOAD = "<6h"
FSR_PAYLOAD = "<5H"
ACCEL_LSB_PER_G = 4096.0
GYRO_LSB_PER_DPS = 32.8
STANDARD_GRAVITY = 9.80665
ADC_MAX = 4095


def frame_size(payload_format: str) -> int:
    return HEADER_SIZE + struct.calcsize(payload_format) + 1


def encode_frame(seq: int, payload_format: str, values) -> bytes:
    body = struct.pack("<H", seq % SEQ_MODULUS) + struct.pack(payload_format, *values)
    return SYNC + body + bytes([(-sum(body)) & 0xFF])


class FrameParser:
    """Finds valid frames of one payload layout in a byte stream; resynchronises on garbage."""

    def __init__(self, payload_format: str):
        self.payload_format = payload_format
        self.size = frame_size(payload_format)
        self._buffer = bytearray()
        self.garbage_bytes = 0
        self.frames = 0

    def reset(self):
        self._buffer.clear()

    def feed(self, data: bytes):
        """Returns (seq (n,) int64, values (n, k) int) of the complete valid frames so far."""
        self._buffer += data
        buffer, size = self._buffer, self.size
        bodies = []
        position, end = 0, len(buffer)
        while True:
            start = buffer.find(SYNC, position)
            if start < 0:
                keep = end - 1 if end and buffer[-1] == SYNC[0] else end
                self.garbage_bytes += max(0, keep - position)
                position = max(position, keep)
                break
            if end - start < size:
                self.garbage_bytes += start - position
                position = start
                break
            body = buffer[start + len(SYNC):start + size]
            if sum(body) & 0xFF == 0:
                self.garbage_bytes += start - position
                bodies.append(bytes(body[:-1]))
                position = start + size
            else:
                self.garbage_bytes += start + 1 - position
                position = start + 1
        del buffer[:position]
        self.frames += len(bodies)
        width = struct.calcsize(self.payload_format) // 2
        if not bodies:
            return np.empty(0, dtype=np.int64), np.empty((0, width), dtype=np.int64)
        raw = np.frombuffer(b"".join(bodies), dtype=np.uint8).reshape(len(bodies), -1)
        seq = raw[:, 0].astype(np.int64) | (raw[:, 1].astype(np.int64) << 8)
        kind = "<i2" if self.payload_format == IMU_PAYLOAD else "<u2"
        values = raw[:, 2:].copy().view(kind).reshape(len(bodies), width).astype(np.int64)
        return seq, values


def imu_counts_to_si(counts: np.ndarray):
    """(n, 6) raw IMU counts -> (accel m/s^2 (n, 3), gyro rad/s (n, 3)) float64."""
    counts = np.asarray(counts, dtype=np.float64)
    accel = counts[:, :3] / ACCEL_LSB_PER_G * STANDARD_GRAVITY
    gyro = np.deg2rad(counts[:, 3:] / GYRO_LSB_PER_DPS)
    return accel, gyro


def imu_si_to_counts(accel_mps2: np.ndarray, gyro_rads: np.ndarray) -> np.ndarray:
    """The inverse, saturating at the int16 range as the sensor does."""
    accel = np.asarray(accel_mps2, dtype=np.float64) / STANDARD_GRAVITY * ACCEL_LSB_PER_G
    gyro = np.rad2deg(np.asarray(gyro_rads, dtype=np.float64)) * GYRO_LSB_PER_DPS
    return np.clip(np.rint(np.concatenate([accel, gyro], axis=-1)), -32768, 32767).astype(np.int64)
