"""tip_force_node on real topics: the paxini backend through paxini-sdk's real serial path to emulated Paxini
boards on pseudo-terminals, the generic serial fallback over a pty, and the grip-force reduction."""
import os
import threading
import time
import tty

import pytest
from rclpy.parameter import Parameter

from forceband_msgs.msg import GripForce, GripperState
from forceband_ur5.nodes.tip_force_node import TipForceNode
from forceband_ur5.tipforce.paxini_emulator import PaxiniBoardEmulator
from forceband_ur5.tipforce.sources import SensorError, SerialLineSource, grip_force
from forceband_ur5.topics import TOPIC_GRIP_FORCE, TOPIC_GRIPPER_STATE


def test_grip_force_is_the_mean_jaw_normal_force():
    assert grip_force([1.0, 2.0, 1.5, 1.5], [0, 0, 1, 1]) == pytest.approx(3.0)
    with pytest.raises(ValueError):
        grip_force([1.0, 2.0], [0, 0, 1])
    with pytest.raises(SensorError, match="non-finite"):
        grip_force([float("nan"), 1.0], [0, 1])


def _listen(ros_graph):
    probe = ros_graph.node("tip_probe")
    received = []
    probe.create_subscription(GripForce, TOPIC_GRIP_FORCE, received.append, 500)
    return probe, received


def test_paxini_backend_reads_four_boards_over_ptys(ros_graph):
    boards = [PaxiniBoardEmulator() for _ in range(4)]
    for board in boards:
        board.__enter__()
    try:
        for board, counts in zip(boards, (20, 30, 25, 25)):
            board.fz_counts = counts
        node = ros_graph.add(TipForceNode(context=ros_graph.context, parameter_overrides=[
            Parameter("backend", value="paxini"), Parameter("ports", value=[b.port for b in boards]),
            Parameter("counts_per_newton", value=10.0), Parameter("rate_hz", value=250.0)]))
        _, received = _listen(ros_graph)
        assert ros_graph.wait_for(lambda: len(received) > 20, 10.0)
        last = received[-1]
        assert list(last.sensor_forces_n) == pytest.approx([2.0, 3.0, 2.5, 2.5])
        assert last.grip_force_n == pytest.approx(5.0)
        assert all(board.calibrations == 1 for board in boards), "zeroed once at start"
        stamps = [m.header.stamp.sec + m.header.stamp.nanosec * 1e-9 for m in received[-20:]]
        assert all(b > a for a, b in zip(stamps, stamps[1:])), "stamped at read time, in order"
        boards[2].silent = True
        count = node.published
        time.sleep(0.3)
        assert node.published - count < 3, "a silent board stops the stream rather than publishing stale data"
        boards[2].silent = False
        assert ros_graph.wait_for(lambda: node.published > count + 10, 10.0), "recovers when the board answers"
    finally:
        for board in boards:
            board.__exit__(None, None, None)


def test_paxini_backend_needs_one_jaw_per_board(ros_graph):
    from forceband_driver.ros_common import ParameterError

    with pytest.raises(ParameterError, match="one jaw per Paxini board"):
        TipForceNode(context=ros_graph.context, parameter_overrides=[
            Parameter("backend", value="paxini"), Parameter("ports", value=["/dev/null"])])


def test_rate_below_200_hz_is_rejected(ros_graph):
    from forceband_driver.ros_common import ParameterError

    with pytest.raises(ParameterError, match="at least 200"):
        TipForceNode(context=ros_graph.context, parameter_overrides=[Parameter("rate_hz", value=50.0)])


@pytest.fixture
def line_device():
    master, slave = os.openpty()
    tty.setraw(slave)
    stop = threading.Event()
    lines = [b"1.0 1.0 2.0 0.5\n"]

    def write():
        while not stop.is_set():
            os.write(master, lines[0])
            time.sleep(0.002)

    thread = threading.Thread(target=write, daemon=True)
    thread.start()
    yield os.ttyname(slave), lines
    stop.set()
    thread.join(timeout=1.0)
    os.close(master)
    os.close(slave)


def test_serial_fallback_over_a_pty(ros_graph, line_device):
    port, _ = line_device
    ros_graph.add(TipForceNode(context=ros_graph.context, parameter_overrides=[
        Parameter("backend", value="serial"), Parameter("ports", value=[port]), Parameter("baudrate", value=115200)]))
    _, received = _listen(ros_graph)
    assert ros_graph.wait_for(lambda: len(received) > 10, 10.0)
    assert received[-1].grip_force_n == pytest.approx(2.25)


def _errors(source, reads=200):
    """Error messages of `reads` consecutive reads (the device streams continuously, so older lines still in
    the pty buffer come first)."""
    messages = []
    for _ in range(reads):
        try:
            source.read()
        except SensorError as error:
            messages.append(str(error))
    return messages


def test_serial_fallback_rejects_garbage_lines(line_device):
    port, lines = line_device
    source = SerialLineSource(port, 4)
    lines[0] = b"\xff\xfeHELLO\n"
    assert any("expected 4 numbers in newtons" in m for m in _errors(source))
    lines[0] = b"1 2 3\n"
    assert any("has 3 values, expected 4" in m for m in _errors(source))
    source.close()


def test_serial_fallback_wrong_port_is_explained():
    with pytest.raises(SensorError, match="cannot open /dev/does-not-exist"):
        SerialLineSource("/dev/does-not-exist", 4)


def test_sim_backend_follows_the_gripper_aperture(ros_graph):
    ros_graph.add(TipForceNode(context=ros_graph.context, parameter_overrides=[
        Parameter("backend", value="sim"), Parameter("sim_object", value="face_wash")]))
    probe, received = _listen(ros_graph)
    gripper = probe.create_publisher(GripperState, TOPIC_GRIPPER_STATE, 10)

    def squeezed():
        gripper.publish(GripperState(activated=True, aperture_mm=38.0))
        return received and abs(received[-1].grip_force_n - 7.07) < 0.3

    assert ros_graph.wait_for(squeezed, 10.0)
