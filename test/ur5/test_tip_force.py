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


class LineDevice:
    """A microcontroller on a pseudo-terminal printing `line` every 2 ms; unplug() closes its side."""

    def __init__(self):
        self._master, self._slave = os.openpty()
        tty.setraw(self._slave)
        self.port = os.ttyname(self._slave)
        self.line = b"1.0 1.0 2.0 0.5\n"
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._write, daemon=True)
        self._thread.start()

    def _write(self):
        while not self._stop.is_set():
            os.write(self._master, self.line)
            time.sleep(0.002)

    def unplug(self):
        if not self._stop.is_set():
            self._stop.set()
            self._thread.join(timeout=1.0)
            os.close(self._master)

    def close(self):
        self.unplug()
        os.close(self._slave)


@pytest.fixture
def line_device():
    device = LineDevice()
    yield device
    device.close()


def test_serial_fallback_over_a_pty(ros_graph, line_device):
    ros_graph.add(TipForceNode(context=ros_graph.context, parameter_overrides=[
        Parameter("backend", value="serial"), Parameter("ports", value=[line_device.port]),
        Parameter("baudrate", value=115200)]))
    _, received = _listen(ros_graph)
    assert ros_graph.wait_for(lambda: len(received) > 10, 10.0)
    assert received[-1].grip_force_n == pytest.approx(2.25)


def test_serial_fallback_unplugged_mid_stream_is_reported_and_retried(ros_graph, line_device):
    from diagnostic_msgs.msg import DiagnosticArray

    from forceband_driver.schema import TOPIC_DIAGNOSTICS

    node = ros_graph.add(TipForceNode(context=ros_graph.context, parameter_overrides=[
        Parameter("backend", value="serial"), Parameter("ports", value=[line_device.port]),
        Parameter("reconnect_period_s", value=0.1)]))
    probe, received = _listen(ros_graph)
    diagnostics = []
    probe.create_subscription(DiagnosticArray, TOPIC_DIAGNOSTICS, diagnostics.append, 50)
    assert ros_graph.wait_for(lambda: len(received) > 10, 10.0)
    line_device.unplug()

    def reported():
        return [s.message for d in diagnostics for s in d.status
                if s.level == s.ERROR and line_device.port in s.message]

    assert ros_graph.wait_for(lambda: reported(), 10.0), "an unplugged sensor is reported on /diagnostics"
    assert "retrying" in reported()[0]
    time.sleep(0.3)
    assert node._thread.is_alive(), "the read loop survives the unplug and keeps retrying"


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
    source = SerialLineSource(line_device.port, 4)
    line_device.line = b"\xff\xfeHELLO\n"
    assert any("expected 4 numbers in newtons" in m for m in _errors(source))
    line_device.line = b"1 2 3\n"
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
