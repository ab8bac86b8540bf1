"""The Robotiq emulator against the client pattern users run on a UR (ur_rtde's examples RobotiqGripper): one
`SET POS .. SPE .. FOR .. GTO 1` line, wait until `GET PRE` echoes the request, poll `GET OBJ` until it is no
longer 0 (moving), then read `GET POS`. Over a real loopback socket; the client below is written the way that
class drives the URCap server (one line per request, one reply per line)."""
import socket
import time

import pytest

from forceband_ur5.robotiq.emulator import UrcapEmulator

MOVING, OPENING_CONTACT, CLOSING_CONTACT, AT_DEST = 0, 1, 2, 3


class UrcapLineClient:
    def __init__(self, port: int):
        self.socket = socket.create_connection(("127.0.0.1", port), timeout=2.0)
        self.trace = []
        """(monotonic s, variable, value) of every GET, to look at what a client saw while waiting."""

    def close(self):
        self.socket.close()

    def _ask(self, line: str) -> str:
        self.socket.sendall(f"{line}\n".encode("ascii"))
        return self.socket.recv(1024).decode("ascii").strip()

    def set_vars(self, **variables):
        line = "SET " + " ".join(f"{name} {value}" for name, value in variables.items())
        assert self._ask(line) == "ack", line

    def get_var(self, variable: str) -> int:
        name, value = self._ask(f"GET {variable}").split()
        assert name == variable
        self.trace.append((time.monotonic(), variable, int(value)))
        return int(value)

    def activate(self, timeout_s: float = 5.0):
        """Reset (ACT 0, ATR 0) until STA reads 0, then ACT 1 and wait for STA 3, as the example class does."""
        deadline = time.monotonic() + timeout_s
        self.set_vars(ACT=0)
        self.set_vars(ATR=0)
        while self.get_var("ACT") != 0 or self.get_var("STA") != 0:
            assert time.monotonic() < deadline
        self.set_vars(ACT=1)
        while self.get_var("ACT") != 1 or self.get_var("STA") != 3:
            assert time.monotonic() < deadline
            time.sleep(0.01)

    def move_and_wait_for_pos(self, position: int, speed: int, force: int, timeout_s: float = 5.0):
        deadline = time.monotonic() + timeout_s
        self.set_vars(POS=position, SPE=speed, FOR=force, GTO=1)
        while self.get_var("PRE") != position:
            assert time.monotonic() < deadline, "PRE never echoed the request"
            time.sleep(0.001)
        status = self.get_var("OBJ")
        while status == MOVING:
            assert time.monotonic() < deadline, "OBJ never left 'moving'"
            self.get_var("POS")
            status = self.get_var("OBJ")
        return self.get_var("POS"), status


@pytest.fixture
def client_on(request):
    emulators, clients = [], []

    def start(object_name=None):
        emulator = UrcapEmulator(object_name=object_name).__enter__()
        emulators.append(emulator)
        client = UrcapLineClient(emulator.port)
        clients.append(client)
        client.activate()
        return emulator, client

    yield start
    for client in clients:
        client.close()
    for emulator in emulators:
        emulator.close()


def test_a_move_in_free_space_returns_the_final_position_not_the_old_one(client_on):
    emulator, client = client_on()
    assert client.get_var("POS") == 0
    position, status = client.move_and_wait_for_pos(128, 255, 0)
    assert status == AT_DEST
    assert position in (127, 128, 129)
    assert emulator.aperture_mm == pytest.approx(85.0 / 2, abs=0.5)
    seen = [value for _, name, value in client.trace if name == "POS"]
    assert len({value for value in seen if 5 < value < 120}) > 3, "POS follows the jaws while they move"
    assert seen == sorted(seen)


def test_a_close_on_the_ketchup_bottle_ends_in_contact(client_on):
    emulator, client = client_on("ketchup")
    position, status = client.move_and_wait_for_pos(255, 255, 0)
    assert status == CLOSING_CONTACT
    assert 43.0 < emulator.aperture_mm < 46.5     # contact at 46 mm, 20 N at 44 mm
    assert emulator.device.calibration.aperture_mm(position) == pytest.approx(emulator.aperture_mm, abs=0.5)
    client.set_vars(POS=255, SPE=255, FOR=0, GTO=1)
    assert client.get_var("OBJ") == CLOSING_CONTACT, "an unchanged request repeated is no new motion"
    position, status = client.move_and_wait_for_pos(0, 255, 0)
    assert (position, status) == (0, AT_DEST)


def test_obj_reads_moving_from_the_pre_echo_until_the_jaws_stop(client_on):
    """The gap between the PRE echo and the jaws starting (the command delay) reads OBJ 0, never the old 3."""
    _, client = client_on()
    client.set_vars(POS=200, SPE=255, FOR=0, GTO=1)
    assert client.get_var("PRE") == 200
    polls = []
    while not polls or polls[-1][1] == MOVING:
        polls.append((client.get_var("POS"), client.get_var("OBJ")))
    assert polls[0] == (0, MOVING), "at the echo the jaws have not moved yet and OBJ already says moving"
    # POS and OBJ are two requests: the jaws may still move between them, so the rest position is read after OBJ
    assert polls[-1][1] == AT_DEST and client.get_var("POS") in (199, 200, 201)
    assert all(status == MOVING for _, status in polls[:-1])


def test_gto_0_stops_the_fingers_where_they_are(client_on):
    emulator, client = client_on()
    client.set_vars(POS=255, SPE=0, FOR=0, GTO=1)
    while client.get_var("POS") < 40:
        time.sleep(0.005)
    client.set_vars(GTO=0)
    time.sleep(0.3)
    stopped = client.get_var("POS")
    time.sleep(0.2)
    assert client.get_var("POS") == stopped < 100
    assert emulator.aperture_mm > 50.0
