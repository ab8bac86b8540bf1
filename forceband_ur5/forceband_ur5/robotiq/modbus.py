"""Robotiq 2F over Modbus RTU (the USB/RS-485 adapter), through pymodbus.

Register map (Robotiq 2F-85/140 manual, Modbus RTU section): slave id 9, 115200 baud 8N1. The robot output
(our request) is three holding registers from 0x03E8 written with function 16; the robot input (the gripper
status) is three input registers from 0x07D0 read with function 4. Each register carries two bytes, high first:
  output  byte0 action request (rACT bit 0, rGTO bit 3), bytes 1-2 reserved, byte3 rPR position request,
          byte4 rSP speed, byte5 rFR force
  input   byte0 gripper status (gACT bit 0, gGTO bit 3, gSTA bits 4-5, gOBJ bits 6-7), byte1 reserved,
          byte2 gFLT fault, byte3 gPR position request echo, byte4 gPO position, byte5 gCU current
The transport offers the same set(**registers) / read_status() as the URCap client."""
from forceband_ur5.robotiq.urcap import GripperLinkError

OUTPUT_ADDRESS = 0x03E8
INPUT_ADDRESS = 0x07D0
REGISTER_COUNT = 3
BAUDRATE = 115200
WRITABLE = ("ACT", "GTO", "POS", "SPE", "FOR")


def encode_output(request: dict) -> list:
    action = (request["ACT"] & 1) | ((request["GTO"] & 1) << 3)
    return [action << 8, request["POS"] & 0xFF, ((request["SPE"] & 0xFF) << 8) | (request["FOR"] & 0xFF)]


def decode_output(registers) -> dict:
    action = registers[0] >> 8
    return {"ACT": action & 1, "GTO": (action >> 3) & 1, "POS": registers[1] & 0xFF, "SPE": registers[2] >> 8,
            "FOR": registers[2] & 0xFF}


def encode_input(status: dict) -> list:
    byte0 = (status["ACT"] & 1) | ((status["GTO"] & 1) << 3) | ((status["STA"] & 3) << 4) | ((status["OBJ"] & 3) << 6)
    return [byte0 << 8, status["FLT"] & 0xFF, ((status["PRE"] & 0xFF) << 8) | (status["POS"] & 0xFF)]


def decode_input(registers) -> dict:
    byte0 = registers[0] >> 8
    return {"STA": (byte0 >> 4) & 3, "OBJ": (byte0 >> 6) & 3, "FLT": registers[1] & 0x0F,
            "PRE": registers[2] >> 8, "POS": registers[2] & 0xFF}


class ModbusRtuTransport:
    def __init__(self, port: str, slave_id: int = 9, timeout_s: float = 0.5, baudrate: int = BAUDRATE):
        from pymodbus.client import ModbusSerialClient

        self.port = port
        self.slave_id = slave_id
        self._client = ModbusSerialClient(port, baudrate=baudrate, bytesize=8, parity="N", stopbits=1,
                                          timeout=timeout_s, retries=0)
        self._request = {"ACT": 0, "GTO": 0, "POS": 0, "SPE": 255, "FOR": 0}

    def connect(self) -> None:
        if not self._client.connect():
            raise GripperLinkError(f"cannot open {self.port} for Modbus RTU; check the USB/RS-485 adapter, the port "
                                   "name and its permissions (dialout group)")

    def close(self) -> None:
        self._client.close()

    def _check(self, result, what: str):
        if result.isError():
            raise GripperLinkError(f"Modbus {what} on {self.port} (slave {self.slave_id}) failed: {result}; check "
                                   "the wiring, the slave id and that the gripper is powered")
        return result

    def set(self, **variables: int) -> None:
        unknown = set(variables) - set(WRITABLE)
        if unknown:
            raise ValueError(f"not writable over Modbus: {sorted(unknown)}")
        self._request.update({k: int(v) for k, v in variables.items()})
        from pymodbus.exceptions import ModbusException
        try:
            self._check(self._client.write_registers(OUTPUT_ADDRESS, encode_output(self._request),
                                                     device_id=self.slave_id), "write")
        except ModbusException as error:
            raise GripperLinkError(f"Modbus write on {self.port} failed: {error}") from error

    def read_status(self) -> dict:
        from pymodbus.exceptions import ModbusException
        try:
            result = self._check(self._client.read_input_registers(INPUT_ADDRESS, count=REGISTER_COUNT,
                                                                   device_id=self.slave_id), "read")
        except ModbusException as error:
            raise GripperLinkError(f"Modbus read on {self.port} failed: {error}") from error
        return decode_input(result.registers)
