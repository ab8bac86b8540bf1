"""The serial conversation with a ForceBand microcontroller (IMU or FSR board), no ROS."""
import time

import numpy as np

from forceband_driver.mcu import framing
from forceband_driver.schema import SAMPLE_RATE_HZ
from forceband_driver.serial_link import DeviceError, DeviceSession, read_reply
from forceband_driver.stream import DeviceStream

IDENTIFY_TIMEOUT_S = 2.0


class McuSession(DeviceSession):
    """Identify ('?'), start ('b'), stop ('s'); frames -> `decode(values)` rows -> stamped runs
    handed to `on_runs(list[SampleRun])` from the reader thread."""

    def __init__(self, device_name: str, payload_format: str, decode, on_runs):
        self.device_name = device_name
        self.parser = framing.FrameParser(payload_format)
        self.stream = DeviceStream(SAMPLE_RATE_HZ, framing.SEQ_MODULUS)
        self.sample_rate = SAMPLE_RATE_HZ
        self._decode = decode
        self._on_runs = on_runs

    def handshake(self, port) -> str:
        port.write(framing.STOP)
        time.sleep(0.05)
        port.reset_input_buffer()
        port.write(framing.IDENTIFY)
        try:
            reply = read_reply(port, b"\n", IDENTIFY_TIMEOUT_S).decode("ascii", "replace")
        except DeviceError as error:
            raise DeviceError(f"no identity reply to '?' ({error}); is this the {self.device_name} port?") from None
        identity = next((line for line in reply.splitlines() if line.startswith("FORCEBAND-")), "")
        if not identity.startswith(self.device_name):
            raise DeviceError(f"expected a {self.device_name} but the device says {reply.strip()[:60]!r}; "
                              "check the `port` parameter")
        rate = dict(field.split("=", 1) for field in identity.split()[2:] if "=" in field).get("rate")
        if rate is None or float(rate) != self.sample_rate:
            raise DeviceError(f"{self.device_name} reports rate={rate}, the driver expects {self.sample_rate:g} Hz")
        return identity.split()[0] + " v" + identity.split()[1]

    def start(self, port):
        self.parser.reset()
        port.write(framing.START)

    def stop(self, port):
        port.write(framing.STOP)

    def reconnected(self):
        self.stream.reconnected()

    def feed(self, data: bytes, arrival_ns: int):
        seq, values = self.parser.feed(data)
        if len(seq):
            self._on_runs(self.stream.add(seq, self._decode(values), arrival_ns))


def decode_imu(values: np.ndarray) -> np.ndarray:
    """Raw frame values -> (n, 6) float64 [accel m/s^2, gyro rad/s]."""
    accel, gyro = framing.imu_counts_to_si(values)
    return np.concatenate([accel, gyro], axis=1)
