"""gripper_node on real ROS topics against the URCap emulator over a real loopback TCP socket and the Modbus RTU
emulator over a real pseudo-terminal."""
import socket

import pytest
from rclpy.parameter import Parameter

from forceband_msgs.msg import GripperCommand, GripperState
from forceband_ur5.nodes.gripper_node import GripperNode
from forceband_ur5.robotiq.emulator import UrcapEmulator
from forceband_ur5.topics import TOPIC_GRIPPER_COMMAND, TOPIC_GRIPPER_STATE


def _start(ros_graph, port, **extra):
    overrides = [Parameter("port", value=port), Parameter("reconnect_period_s", value=0.1),
                 Parameter("timeout_s", value=0.3)]
    overrides += [Parameter(name, value=value) for name, value in extra.items()]
    node = ros_graph.add(GripperNode(context=ros_graph.context, parameter_overrides=overrides))
    probe = ros_graph.node("gripper_probe")
    states = []
    probe.create_subscription(GripperState, TOPIC_GRIPPER_STATE, states.append, 50)
    commands = probe.create_publisher(GripperCommand, TOPIC_GRIPPER_COMMAND, 10)
    return node, states, commands


def _close(commands, aperture_mm=0.0):
    msg = GripperCommand(aperture_mm=aperture_mm, speed_mm_s=150.0, force_limit_n=20.0)
    commands.publish(msg)


def test_closes_on_an_object_and_reports_contact(ros_graph):
    with UrcapEmulator(object_name="mustard") as emulator:
        _, states, commands = _start(ros_graph, emulator.port)
        assert ros_graph.wait_for(lambda: states and states[-1].activated, 10.0)
        assert states[-1].aperture_mm == pytest.approx(85.0, abs=0.5)
        assert not states[-1].object_detected
        assert ros_graph.wait_for(lambda: (_close(commands), states[-1].object_detected)[1], 10.0)
        state = states[-1]
        assert 48.0 < state.aperture_mm < 54.0          # stopped on the mustard bottle (contact 54 mm)
        assert state.object_status == GripperState.OBJECT_CONTACT_CLOSING
        assert state.requested_position == 255
        assert state.fault == ""


def test_a_non_finite_command_is_ignored_and_the_next_one_obeyed(ros_graph):
    with UrcapEmulator() as emulator:
        node, states, commands = _start(ros_graph, emulator.port)
        assert ros_graph.wait_for(lambda: states and states[-1].activated, 10.0)
        _close(commands, float("nan"))
        count = len(states)
        assert ros_graph.wait_for(lambda: len(states) > count + 20, 10.0), "the device loop keeps polling"
        assert states[-1].aperture_mm == pytest.approx(85.0, abs=0.5) and states[-1].fault == ""
        assert node._thread.is_alive()
        assert ros_graph.wait_for(lambda: (_close(commands, 42.5), abs(states[-1].aperture_mm - 42.5) < 0.5)[1], 10.0)


def test_calibration_maps_counts_to_millimetres(ros_graph):
    with UrcapEmulator() as emulator:
        _, states, commands = _start(ros_graph, emulator.port, open_count=0, open_mm=85.0, closed_count=255,
                                     closed_mm=0.0)
        assert ros_graph.wait_for(lambda: states and states[-1].activated, 10.0)
        assert ros_graph.wait_for(lambda: (_close(commands, 42.5), abs(states[-1].aperture_mm - 42.5) < 0.5)[1], 10.0)
        assert states[-1].position in (127, 128)


def test_reports_and_recovers_from_a_dropped_connection(ros_graph):
    with UrcapEmulator() as emulator:
        _, states, _ = _start(ros_graph, emulator.port)
        assert ros_graph.wait_for(lambda: states and states[-1].activated, 10.0)
        emulator.drop_connections()
        assert ros_graph.wait_for(lambda: "closed the connection" in states[-1].fault
                                  or "failed" in states[-1].fault, 10.0)
        assert "retrying" in states[-1].fault
        assert ros_graph.wait_for(lambda: states[-1].fault == "" and states[-1].activated, 10.0)


def test_reports_garbage_answers_then_recovers(ros_graph):
    with UrcapEmulator() as emulator:
        _, states, _ = _start(ros_graph, emulator.port)
        assert ros_graph.wait_for(lambda: states and states[-1].activated, 10.0)
        emulator.answer_garbage = True
        assert ros_graph.wait_for(lambda: "does not speak the URCap protocol" in states[-1].fault, 10.0)
        emulator.answer_garbage = False
        assert ros_graph.wait_for(lambda: states[-1].fault == "" and states[-1].activated, 10.0)


def test_nothing_listening_is_a_clear_fault(ros_graph):
    with socket.socket() as placeholder:
        placeholder.bind(("127.0.0.1", 0))
        free_port = placeholder.getsockname()[1]
    _, states, _ = _start(ros_graph, free_port)
    assert ros_graph.wait_for(lambda: states and "cannot reach the Robotiq URCap server" in states[-1].fault, 10.0)
    assert not states[-1].activated


def test_rejects_a_bad_parameter(ros_graph):
    from forceband_driver.ros_common import ParameterError

    with pytest.raises(ParameterError, match="transport must be 'urcap' or 'modbus'"):
        GripperNode(context=ros_graph.context, parameter_overrides=[Parameter("transport", value="usb")])


def test_modbus_rtu_over_a_pty(ros_graph):
    from forceband_ur5.robotiq.modbus_emulator import ModbusRtuEmulator

    with ModbusRtuEmulator(object_name="ketchup") as emulator:
        _, states, commands = _start(ros_graph, 63352, transport="modbus", serial_port=emulator.port)
        assert ros_graph.wait_for(lambda: states and states[-1].activated, 10.0)
        assert ros_graph.wait_for(lambda: (_close(commands), states[-1].object_detected)[1], 10.0)
        assert 43.0 < states[-1].aperture_mm < 46.0      # ketchup: contact at 46 mm, 20 N at 44 mm
        emulator.corrupt = True
        assert ros_graph.wait_for(lambda: "Modbus read" in states[-1].fault, 10.0)
        emulator.corrupt = False
        assert ros_graph.wait_for(lambda: states[-1].fault == "" and states[-1].activated, 10.0)


def test_modbus_missing_port_is_a_clear_fault(ros_graph):
    _, states, _ = _start(ros_graph, 63352, transport="modbus", serial_port="/dev/does-not-exist")
    assert ros_graph.wait_for(lambda: states and "cannot open /dev/does-not-exist" in states[-1].fault, 10.0)
