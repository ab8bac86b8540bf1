"""The driver nodes on real topics, fed by the emulators over real ptys."""
import importlib
import inspect
import time

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from rclpy.parameter import Parameter

from forceband_driver.cyton import protocol
from forceband_driver.emulators.pty_device import Faults
from forceband_driver.nodes.cyton_node import CytonNode
from forceband_driver.nodes.fingertip_force_node import FingertipForceNode
from forceband_driver.nodes.imu_node import ImuNode
from forceband_driver.ros_common import STREAM_QOS
from forceband_driver.schema import (ANATOMICAL_CHANNELS, SAMPLE_RATE_HZ, TOPIC_DIAGNOSTICS, TOPIC_EMG,
                                     TOPIC_FINGERTIP_FORCE, TOPIC_IMU)

NODE_CLASSES = {"cyton": CytonNode, "imu": ImuNode, "fsr": FingertipForceNode}


def start_node(ros_graph, kind, port, **parameters):
    overrides = [Parameter("port", value=str(port)), Parameter("retry_s", value=0.3)]
    overrides += [Parameter(name, value=value) for name, value in parameters.items()]
    return ros_graph.add(NODE_CLASSES[kind](context=ros_graph.context, parameter_overrides=overrides))


def subscribe(ros_graph, message_type, topic, qos=STREAM_QOS):
    received = []
    ros_graph.node(f"listener_{len(ros_graph._nodes)}").create_subscription(message_type, topic, received.append, qos)
    return received


def subscribe_diagnostics(ros_graph):
    return subscribe(ros_graph, DiagnosticArray, TOPIC_DIAGNOSTICS, 50)


def statuses(diagnostics, suffix):
    return [s for array in list(diagnostics) for s in array.status if s.name.endswith(suffix)]


def fill(message, depth=0):
    """Gives every field of a ROS message a non-default value, recursively."""
    scalars = {"float": 1.5, "double": 2.5, "boolean": True, "string": "forceband", "octet": b"\x07",
               "char": "c", "int8": -3, "uint8": 3, "int16": -300, "uint16": 300, "int32": -70000,
               "uint32": 70000, "int64": -(2 ** 40), "uint64": 2 ** 40}
    for name, kind in message.get_fields_and_field_types().items():
        element = kind.split("<", 1)[1].rstrip(">").split(",")[0] if kind.startswith("sequence<") else kind.split("[")[0]
        if element in scalars:
            value = scalars[element]
            if kind.startswith("sequence<") or "[" in kind:
                value = [value] * (int(kind.split("[")[1].rstrip("]")) if "[" in kind else 3)
            setattr(message, name, value)
        elif not kind.startswith("sequence<") and "[" not in kind and depth < 4:
            fill(getattr(message, name), depth + 1)
    return message


def test_every_message_type_round_trips_between_two_nodes(ros_graph):
    module = importlib.import_module("forceband_msgs.msg")
    types = [cls for _, cls in inspect.getmembers(module, inspect.isclass) if hasattr(cls, "get_fields_and_field_types")]
    assert {cls.__name__ for cls in types} >= {"EmgSamples", "FingerForces"}
    sender, receiver = ros_graph.node("sender"), ros_graph.node("receiver")
    for cls in types:
        received = []
        topic = f"/roundtrip/{cls.__name__}"
        receiver.create_subscription(cls, topic, received.append, STREAM_QOS)
        publisher = sender.create_publisher(cls, topic, STREAM_QOS)
        sent = fill(cls())
        assert sent != cls(), f"{cls.__name__}: the filler set nothing"
        assert ros_graph.wait_for(lambda: publisher.get_subscription_count() > 0, 10.0)
        publisher.publish(sent)
        assert ros_graph.wait_for(lambda: received, 10.0), f"{cls.__name__} never arrived"
        assert received[0] == sent, f"{cls.__name__} changed on the way"


@pytest.mark.parametrize("daisy", [False, True], ids=["8ch", "daisy16ch"])
def test_cyton_node_streams_every_sample_without_drops(ros_graph, emulate, subject_rows, daisy):
    from forceband_msgs.msg import EmgSamples

    emulator = emulate("cyton", daisy=daisy)
    received = subscribe(ros_graph, EmgSamples, TOPIC_EMG)
    diagnostics = subscribe_diagnostics(ros_graph)
    node = start_node(ros_graph, "cyton", emulator.link.path, daisy=daisy, block_size=25)
    rate = SAMPLE_RATE_HZ / 2 if daisy else SAMPLE_RATE_HZ
    assert ros_graph.wait_for(lambda: sum(m.num_samples for m in received) >= 2 * rate, 15.0)
    node.trigger_deactivate()
    time.sleep(0.3)
    messages = list(received)
    names = list(ANATOMICAL_CHANNELS) + ([f"CH{n}" for n in range(9, 17)] if daisy else [])
    assert all(m.channel_names == names and m.sample_rate == rate for m in messages)
    starts = [m.first_sample_index for m in messages]
    assert starts == [25 * k for k in range(len(messages))], "gap or reordering without any fault injected"
    data = np.concatenate([np.asarray(m.data, dtype=np.float32).reshape(m.num_samples, -1) for m in messages])
    slots = np.asarray(emulator.sent_slots[0:2 * len(data):2] if daisy else emulator.sent_slots[:len(data)])
    signals, _ = subject_rows(slots)
    emg = signals.emg_uv[slots]
    if daisy:
        emg = np.concatenate([emg, subject_rows(slots, layout="even")[0].emg_uv[slots]], axis=1)
    gains = [protocol.DEFAULT_GAIN] * emg.shape[1]
    np.testing.assert_array_equal(data, protocol.counts_to_microvolts(protocol.microvolts_to_counts(emg, gains), gains))
    stream_status = statuses(diagnostics, "cyton_node: stream")
    assert stream_status and stream_status[-1].values[3].key == "samples_dropped"
    assert all(s.values[3].value == "0" for s in stream_status)


def test_railed_lead_off_channel_is_reported_on_diagnostics(ros_graph, emulate):
    emulator = emulate("cyton", lead_off_channels=(3,))
    diagnostics = subscribe_diagnostics(ros_graph)
    start_node(ros_graph, "cyton", emulator.link.path)
    assert ros_graph.wait_for(lambda: any(s.level == DiagnosticStatus.WARN and "railed" in s.message
                                          for s in statuses(diagnostics, "cyton_node: channels")), 10.0)
    status = next(s for s in statuses(diagnostics, "cyton_node: channels") if s.level == DiagnosticStatus.WARN)
    assert dict((kv.key, kv.value) for kv in status.values)["railed"] == ANATOMICAL_CHANNELS[2]


def test_unplugged_cyton_is_reported_reconnected_and_the_gap_accounted(ros_graph, emulate):
    from forceband_msgs.msg import EmgSamples

    emulator = emulate("cyton", faults=Faults(unplug_after_s=2.0, unplug_for_s=1.5))
    received = subscribe(ros_graph, EmgSamples, TOPIC_EMG)
    diagnostics = subscribe_diagnostics(ros_graph)
    node = start_node(ros_graph, "cyton", emulator.link.path, block_size=10)
    assert ros_graph.wait_for(lambda: node.link.status.reconnects == 1 and len(received) > 5
                              and received[-1].first_sample_index > 1500, 20.0)
    errors = [s for s in statuses(diagnostics, "cyton_node: connection") if s.level == DiagnosticStatus.ERROR]
    assert errors and str(emulator.link.path) in errors[0].message
    node.trigger_deactivate()
    time.sleep(0.3)
    messages = list(received)
    starts = np.array([m.first_sample_index for m in messages])
    sizes = np.array([m.num_samples for m in messages])
    jumps = np.flatnonzero(starts[1:] != starts[:-1] + sizes[:-1])
    assert len(jumps) == 1
    after = jumps[0] + 1
    gap = starts[after] - (starts[after - 1] + sizes[after - 1])
    # first_sample_index after the replug = the device's samples since the first one, within 5 (20 ms)
    true_index = emulator.sent_slots[int(sizes[:after].sum())] - emulator.sent_slots[0]
    assert gap > 1.5 * SAMPLE_RATE_HZ * 0.9 and abs(starts[after] - true_index) <= 5


def test_wrong_port_is_reported_and_retried_until_the_device_appears(ros_graph, emulate, tmp_path):
    from forceband_msgs.msg import EmgSamples

    diagnostics = subscribe_diagnostics(ros_graph)
    received = subscribe(ros_graph, EmgSamples, TOPIC_EMG)
    port = tmp_path / "cyton"
    start_node(ros_graph, "cyton", port)
    assert ros_graph.wait_for(lambda: any(s.level == DiagnosticStatus.ERROR
                                          for s in statuses(diagnostics, "cyton_node: connection")), 10.0)
    error = next(s for s in statuses(diagnostics, "cyton_node: connection") if s.level == DiagnosticStatus.ERROR)
    assert f"cannot open {port}" in error.message and "Traceback" not in error.message
    emulate("cyton")                                  # plug the device in at that path
    assert ros_graph.wait_for(lambda: len(received) > 5, 15.0)


def test_lifecycle_configure_opens_the_port_and_activate_streams(ros_graph, emulate):
    from forceband_msgs.msg import FingerForces

    emulator = emulate("fsr")
    received = subscribe(ros_graph, FingerForces, TOPIC_FINGERTIP_FORCE)
    node = start_node(ros_graph, "fsr", emulator.link.path, autostart=False)
    assert node.link is None
    node.trigger_configure()
    assert ros_graph.wait_for(lambda: node.link.status.state == "connected", 10.0)
    time.sleep(0.3)
    assert not received and emulator.sent_samples == 0
    node.trigger_activate()
    assert ros_graph.wait_for(lambda: len(received) >= 5, 10.0)
    node.trigger_deactivate()
    assert ros_graph.wait_for(lambda: node.link.status.state == "connected" and not emulator.streaming, 5.0)
    node.trigger_cleanup()
    assert node.link is None


def test_lifecycle_configure_refuses_invalid_parameters_with_a_reason(ros_graph, tmp_path):
    """Driven through the lifecycle (autostart false): configure fails and says why on /diagnostics;
    a valid set is accepted for the next configure. A valid but absent port is no parameter error."""
    from lifecycle_msgs.msg import State
    from rclpy.lifecycle import TransitionCallbackReturn

    diagnostics = subscribe_diagnostics(ros_graph)
    node = start_node(ros_graph, "cyton", tmp_path / "cyton", gain=5, autostart=False)
    assert node.trigger_configure() == TransitionCallbackReturn.FAILURE and node.link is None
    assert ros_graph.wait_for(lambda: statuses(diagnostics, "cyton_node: connection"), 5.0)
    status = statuses(diagnostics, "cyton_node: connection")[-1]
    assert status.level == DiagnosticStatus.ERROR and "gain=5 rejected: gain must be one of" in status.message
    result = node.set_parameters([Parameter("block_size", value=0)])[0]
    assert not result.successful and "block_size=0 rejected" in result.reason
    result = node.set_parameters([Parameter("channel_names", value=["a", "b"])])[0]
    assert not result.successful and "give 8 names (16 with daisy)" in result.reason
    eight = [f"E{k}" for k in range(8)]
    assert node.set_parameters([Parameter("channel_names", value=eight)])[0].successful
    assert node.set_parameters([Parameter("daisy", value=True)])[0].successful    # names and daisy: at configure
    assert node.set_parameters([Parameter("gain", value=24)])[0].successful
    assert node.trigger_configure() == TransitionCallbackReturn.FAILURE
    assert "(daisy=True): give 16 names" in node._config_error
    assert node.set_parameters([Parameter("daisy", value=False)])[0].successful
    assert node.trigger_configure() == TransitionCallbackReturn.SUCCESS
    assert node._state_machine.current_state[0] == State.PRIMARY_STATE_INACTIVE
    assert ros_graph.wait_for(lambda: any(s.level == DiagnosticStatus.ERROR and "cannot open" in s.message
                                          for s in statuses(diagnostics, "cyton_node: connection")), 10.0)


@pytest.mark.parametrize("kind", sorted(NODE_CLASSES))
def test_autostart_with_an_invalid_parameter_raises_the_reason(ros_graph, kind):
    from forceband_driver.ros_common import ParameterError

    with pytest.raises(ParameterError, match=r"port='' rejected: set it to the serial device"):
        start_node(ros_graph, kind, "")


def test_emg_imu_and_force_stamps_line_up_within_one_sample_period(ros_graph, emulate):
    from forceband_msgs.msg import EmgSamples, FingerForces
    from sensor_msgs.msg import Imu

    epoch_ns = time.time_ns()
    emulators = {kind: emulate(kind, epoch_ns=epoch_ns) for kind in NODE_CLASSES}
    topics = {"cyton": (EmgSamples, TOPIC_EMG), "imu": (Imu, TOPIC_IMU), "fsr": (FingerForces, TOPIC_FINGERTIP_FORCE)}
    received = {kind: subscribe(ros_graph, *topics[kind]) for kind in NODE_CLASSES}
    nodes = {kind: start_node(ros_graph, kind, emulators[kind].link.path) for kind in NODE_CLASSES}
    assert ros_graph.wait_for(lambda: len(received["imu"]) >= 4 * SAMPLE_RATE_HZ, 20.0)
    for node in nodes.values():
        node.trigger_deactivate()
    time.sleep(0.3)
    period_ns = 1e9 / SAMPLE_RATE_HZ
    stamps_by_slot = {}
    for kind, messages in received.items():
        emulator = emulators[kind]
        messages = list(messages)
        if kind == "imu":
            indices = np.arange(len(messages))
            stamps = np.array([m.header.stamp.sec * 10 ** 9 + m.header.stamp.nanosec for m in messages])
        else:                                               # every sample of a block: first stamp + k periods
            indices = np.concatenate([m.first_sample_index + np.arange(m.num_samples) for m in messages])
            stamps = np.concatenate([m.header.stamp.sec * 10 ** 9 + m.header.stamp.nanosec
                                     + np.arange(m.num_samples) * period_ns for m in messages])
        known = indices < len(emulator.scheduled_ns)
        settled = known & (indices >= SAMPLE_RATE_HZ)       # after the first second of clock estimation
        error = stamps[settled] - np.asarray(emulator.scheduled_ns)[indices[settled]]
        assert np.percentile(np.abs(error), 95) < period_ns, f"{kind}: stamps off by {np.median(error) / 1e6:.2f} ms"
        stamps_by_slot[kind] = dict(zip(np.asarray(emulator.sent_slots)[indices[settled]].tolist(), stamps[settled]))
    imu = received["imu"]
    assert all(m.header.frame_id == "forceband_imu" for m in imu)
    norms = [np.linalg.norm([m.orientation.w, m.orientation.x, m.orientation.y, m.orientation.z]) for m in imu]
    assert np.allclose(norms, 1.0, atol=1e-4)
    forces = np.concatenate([np.asarray(m.force).reshape(m.num_samples, 5) for m in received["fsr"]])
    assert forces.min() >= 0.0
    common = set(stamps_by_slot["cyton"]) & set(stamps_by_slot["imu"]) & set(stamps_by_slot["fsr"])
    assert len(common) > 20
    spread = np.array([np.ptp([stamps_by_slot[kind][slot] for kind in NODE_CLASSES]) for slot in common])
    assert np.percentile(spread, 95) < period_ns
