"""The device end of a USB-serial adapter, for the robot-side emulators that only answer requests
(the Modbus RTU gripper, the Paxini boards): a raw pseudo-terminal whose slave path is `port`, and
one thread that reads requests and writes the replies."""
import os
import select
import threading
import tty


class PtyResponder:
    """Subclasses implement `split_request(buffer) -> (request or None, rest)` (None: wait for more
    bytes) and `answer(request) -> reply bytes, or None to stay silent`."""

    def __init__(self):
        self._master, self._slave = os.openpty()
        tty.setraw(self._slave)
        self.port = os.ttyname(self._slave)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._loop, daemon=True)

    def __enter__(self):
        self._thread.start()
        return self

    def __exit__(self, *exc):
        self._stop.set()
        self._thread.join(timeout=2.0)
        os.close(self._master)
        os.close(self._slave)

    def split_request(self, buffer: bytes):
        raise NotImplementedError

    def answer(self, request: bytes):
        raise NotImplementedError

    def _loop(self) -> None:
        buffer = b""
        while not self._stop.is_set():
            if not select.select([self._master], [], [], 0.05)[0]:
                continue
            try:
                buffer += os.read(self._master, 256)
            except OSError:
                return
            while True:
                request, buffer = self.split_request(buffer)
                if request is None:
                    break
                reply = self.answer(request)
                if reply:
                    os.write(self._master, reply)
