"""A Robotiq 2F-85 answering Modbus RTU on a pseudo-terminal (the gripper end of the RS-485 adapter), with the
same emulated jaws as the URCap emulator. Serves function 16 at 0x03E8 and function 4 at 0x07D0 (modbus.py);
`silent` stops answering (unplugged), `corrupt` answers with a wrong CRC."""
import struct

from pymodbus.framer.rtu import FramerRTU

from forceband_ur5.robotiq.emulator import EmulatedGripper
from forceband_ur5.pty_responder import PtyResponder
from forceband_ur5.robotiq.modbus import INPUT_ADDRESS, OUTPUT_ADDRESS, REGISTER_COUNT, decode_output, encode_input

WRITE_MULTIPLE, READ_INPUT = 16, 4


def _with_crc(body: bytes) -> bytes:
    """pymodbus returns the Modbus CRC byte-swapped, ready to append big-endian."""
    return body + FramerRTU.compute_CRC(body).to_bytes(2, "big")


class ModbusRtuEmulator(PtyResponder):
    def __init__(self, object_name=None, slave_id: int = 9):
        super().__init__()
        self.device = EmulatedGripper(object_name)
        self.slave_id = slave_id
        self.silent = False
        self.corrupt = False

    def __enter__(self):
        self.device.start()
        return super().__enter__()

    def __exit__(self, *exc):
        super().__exit__(*exc)
        self.device.stop()

    @property
    def aperture_mm(self) -> float:
        return self.device.aperture_mm

    def _reply(self, frame: bytes) -> bytes:
        function = frame[1]
        address, count = struct.unpack(">HH", frame[2:6])
        if function == WRITE_MULTIPLE and address == OUTPUT_ADDRESS and count == REGISTER_COUNT:
            registers = list(struct.unpack(">" + "H" * count, frame[7:7 + 2 * count]))
            with self.device.lock:
                self.device.apply(decode_output(registers))
            return _with_crc(frame[:6])
        if function == READ_INPUT and address == INPUT_ADDRESS and count == REGISTER_COUNT:
            with self.device.lock:
                values = encode_input(self.device.registers)
            return _with_crc(bytes([self.slave_id, function, 2 * count]) + struct.pack(">HHH", *values))
        return _with_crc(bytes([self.slave_id, function | 0x80, 2]))

    @staticmethod
    def _frame_length(buffer: bytes):
        if len(buffer) < 2:
            return None
        if buffer[1] == WRITE_MULTIPLE:
            return 9 + buffer[6] if len(buffer) >= 7 else None
        return 8

    def split_request(self, buffer: bytes):
        """One RTU frame; a frame for another slave or with a bad CRC discards what is buffered."""
        length = self._frame_length(buffer)
        if length is None or len(buffer) < length:
            return None, buffer
        frame = buffer[:length]
        if frame[0] != self.slave_id or _with_crc(frame[:-2]) != frame:
            return None, b""
        return frame, buffer[length:]

    def answer(self, frame: bytes):
        if self.silent:
            return None
        reply = self._reply(frame[:-2])
        if self.corrupt:
            reply = reply[:-2] + bytes([reply[-2] ^ 0xFF, reply[-1]])
        return reply
