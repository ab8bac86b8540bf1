"""One reader thread per serial device: open, handshake, stream, and reconnect forever.

The thread owns the port: every byte written or read goes through it, so commands from the ROS
side (start/stop streaming) are requests it carries out between reads. Any failure (the port does
not exist, the device never answers, it goes silent, it is unplugged) becomes a `LinkStatus`
with a message saying what to check; the thread waits `retry_s` and tries again, so a node never
dies or hangs because of its device.
"""
import dataclasses
import threading
import time

import serial


class DeviceError(Exception):
    """The device answered wrongly or not at all; the message says what to check."""


@dataclasses.dataclass
class LinkStatus:
    state: str            # "connecting" | "connected" | "streaming" | "error" | "closed"
    message: str
    since_ns: int
    reconnects: int = 0


class DeviceSession:
    """The conversation with one kind of device. The link calls these from its reader thread."""

    read_timeout_s = 0.05

    def handshake(self, port: serial.Serial) -> str:
        """Bring a freshly opened device to a known idle state; returns a description of it."""
        raise NotImplementedError

    def start(self, port: serial.Serial):
        raise NotImplementedError

    def stop(self, port: serial.Serial):
        raise NotImplementedError

    def feed(self, data: bytes, arrival_ns: int):
        """Bytes that arrived (complete by host time arrival_ns) while streaming."""
        raise NotImplementedError

    def reconnected(self):
        """The link came back after an outage."""


def read_reply(port: serial.Serial, terminator: bytes, timeout_s: float, max_bytes: int = 4096) -> bytes:
    """Reads until `terminator` (or raises DeviceError after timeout_s / max_bytes)."""
    deadline = time.monotonic() + timeout_s
    reply = bytearray()
    while time.monotonic() < deadline and len(reply) < max_bytes:
        reply += port.read(max(1, port.in_waiting))
        if terminator in reply:
            return bytes(reply)
    got = bytes(reply[:60])
    raise DeviceError(f"no reply ending in {terminator!r} within {timeout_s:.1f} s on {port.port} "
                      f"(got {len(reply)} bytes{': ' + repr(got) if got else ''})")


class SerialLink:
    """Keeps `session` connected to the device at `path`, in a daemon thread."""

    def __init__(self, path: str, baudrate: int, session: DeviceSession, retry_s: float = 1.0,
                 stall_timeout_s: float = 2.0, name: str = "device"):
        self.path = path
        self.baudrate = int(baudrate)
        self.session = session
        self.retry_s = float(retry_s)
        self.stall_timeout_s = float(stall_timeout_s)
        self.name = name
        self.description = ""
        self._status = LinkStatus("connecting", f"opening {path}", time.time_ns())
        self._lock = threading.Lock()
        self._want_streaming = False
        self._stopping = threading.Event()
        self._had_connection = False
        self._thread = threading.Thread(target=self._run, name=f"{name}-serial", daemon=True)

    @property
    def status(self) -> LinkStatus:
        with self._lock:
            return dataclasses.replace(self._status)

    def _set_status(self, state: str, message: str):
        with self._lock:
            if self._status.state != state or self._status.message != message:
                self._status = LinkStatus(state, message, time.time_ns(), self._status.reconnects)

    def open(self):
        self._thread.start()

    def set_streaming(self, streaming: bool):
        self._want_streaming = bool(streaming)

    def close(self, timeout_s: float = 3.0):
        self._want_streaming = False
        self._stopping.set()
        if self._thread.is_alive():
            self._thread.join(timeout_s)
        self._set_status("closed", "closed")

    def _run(self):
        while not self._stopping.is_set():
            try:
                port = serial.Serial(self.path, self.baudrate, timeout=self.session.read_timeout_s,
                                     write_timeout=1.0, exclusive=True)
            except (serial.SerialException, OSError, ValueError) as error:
                reason = getattr(error, "strerror", None) or str(error)
                self._set_status("error", f"cannot open {self.path}: {reason}. Check the `port` "
                                 f"parameter and that the {self.name} is plugged in; retrying every "
                                 f"{self.retry_s:g} s")
                self._stopping.wait(self.retry_s)
                continue
            try:
                self._converse(port)
            except (DeviceError, serial.SerialException, OSError) as error:
                self._set_status("error", f"{self.name} on {self.path}: {error}; reconnecting every "
                                 f"{self.retry_s:g} s")
            finally:
                self._close_quietly(port)
            self._stopping.wait(self.retry_s)

    def _converse(self, port: serial.Serial):
        port.reset_input_buffer()
        self._set_status("connecting", f"handshake with {self.path}")
        self.description = self.session.handshake(port)
        if self._had_connection:
            with self._lock:
                self._status.reconnects += 1
            self.session.reconnected()
        self._had_connection = True
        streaming = False
        last_data = time.monotonic()
        self._set_status("connected", f"{self.description} on {self.path}, idle")
        while not self._stopping.is_set():
            if self._want_streaming != streaming:
                if self._want_streaming:
                    self.session.start(port)
                    last_data = time.monotonic()
                    self._set_status("streaming", f"{self.description} on {self.path}, streaming")
                else:
                    self.session.stop(port)
                    self._set_status("connected", f"{self.description} on {self.path}, idle")
                streaming = self._want_streaming
            data = port.read(1)
            if data and port.in_waiting:
                data += port.read(port.in_waiting)
            now = time.monotonic()
            if data:
                if streaming:
                    self.session.feed(data, time.time_ns())
                last_data = now
            elif streaming and now - last_data > self.stall_timeout_s:
                raise DeviceError(f"no data for {self.stall_timeout_s:g} s while streaming "
                                  "(device stalled or unplugged)")
        if streaming:
            self.session.stop(port)

    @staticmethod
    def _close_quietly(port: serial.Serial):
        try:
            port.close()
        except (serial.SerialException, OSError):
            pass
