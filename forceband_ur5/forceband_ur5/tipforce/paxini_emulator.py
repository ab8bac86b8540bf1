"""A Paxini Serial Converter Board behind a pseudo-terminal: answers the fin_master requests paxini-sdk sends
(calibration write, resultant-force read at 0x03F0) with correctly framed, LRC-checked responses, so the
tip_force_node's paxini backend runs its real serial path in tests."""
from paxini_sdk.protocol import FIN_FUNC_CALIBRATION, FIN_FUNC_FORCE, FIN_HEADER_LEN, lrc
from paxini_sdk.registers import FIN_ADDR_RESULTANT_FORCE

from forceband_ur5.pty_responder import PtyResponder

REQUEST_HEAD = b"\x55\xAA"
RESPONSE_HEAD = b"\xAA\x55"


class PaxiniBoardEmulator(PtyResponder):
    def __init__(self):
        super().__init__()
        self.fz_counts = 0
        self.silent = False
        self.calibrations = 0

    @staticmethod
    def _response(request: bytes, status: int, data: bytes) -> bytes:
        body = bytearray(RESPONSE_HEAD)
        body += (FIN_HEADER_LEN + 1 + len(data) + 1 - 5).to_bytes(2, "little")
        body += request[4:FIN_HEADER_LEN]
        body.append(status)
        body += data
        body.append(lrc(bytes(body)))
        return bytes(body)

    def answer(self, request: bytes):
        if self.silent:
            return None
        func = request[6]
        addr = int.from_bytes(request[7:11], "little")
        if func == FIN_FUNC_CALIBRATION:
            self.calibrations += 1
            return self._response(request, 0x00, b"")
        if func == (FIN_FUNC_FORCE | 0x80) and addr == FIN_ADDR_RESULTANT_FORCE:
            return self._response(request, 0x00, bytes([0, 0, max(0, min(255, int(self.fz_counts)))]))
        return self._response(request, 0x05, b"")

    def split_request(self, buffer: bytes):
        start = buffer.find(REQUEST_HEAD)
        if start < 0 or len(buffer) - start < 4:
            return None, buffer
        total = int.from_bytes(buffer[start + 2:start + 4], "little") + 5
        if len(buffer) - start < total:
            return None, buffer
        return buffer[start:start + total], buffer[start + total:]
