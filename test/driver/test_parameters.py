"""ros_common.declare_parameters on a real node: start-up errors, and `ros2 param set` / `describe`
through the node's real parameter services."""
import pytest
import rclpy
from rclpy.parameter import Parameter
from rclpy.parameter_client import AsyncParameterClient

from forceband_driver.ros_common import ParameterError, ParameterSpec, declare_parameters, positive


def specs(applied):
    return (
        ParameterSpec("rate", 1.0, "playback speed", positive, "rate must be > 0 (1.0 = real time)"),
        ParameterSpec("topics", [""], "topics to replay; empty: all"),
        ParameterSpec("gain", 2.0, "live gain", positive, "gain must be > 0", on_change=applied.append),
    )


def make_node(ros_graph, name, applied, **overrides):
    node = rclpy.create_node(name, context=ros_graph.context,
                             parameter_overrides=[Parameter(k, value=v) for k, v in overrides.items()])
    return node, declare_parameters(node, specs(applied))


def test_bad_values_at_start_up_raise_one_error_naming_each_parameter_and_what_to_do(ros_graph):
    with pytest.raises(ParameterError) as error:
        make_node(ros_graph, "params_bad", [], rate=0.0, topics=[3])
    message = str(error.value)
    assert "rate=0.0 rejected: rate must be > 0 (1.0 = real time)" in message
    assert "topics=[3] rejected: it must be a list of strings" in message


def test_values_come_back_checked_and_an_integer_counts_as_a_number(ros_graph):
    _, values = make_node(ros_graph, "params_int", [], rate=2)
    assert values == {"rate": 2.0, "topics": [""], "gain": 2.0} and isinstance(values["rate"], float)


def test_sets_through_the_parameter_service_are_checked_refused_or_applied(ros_graph):
    applied = []
    node, _ = make_node(ros_graph, "params_set", applied)
    ros_graph.add(node)
    client = AsyncParameterClient(ros_graph.node("params_cli"), "params_set")
    assert client.wait_for_services(timeout_sec=10.0)

    def set_one(name, value):
        future = client.set_parameters([Parameter(name, value=value)])
        assert ros_graph.wait_for(future.done, 10.0)
        return future.result().results[0]

    bad = set_one("rate", -1.0)
    assert not bad.successful and bad.reason == "parameter rate=-1.0 rejected: rate must be > 0 (1.0 = real time)"
    restart = set_one("rate", 3.0)
    assert not restart.successful
    assert restart.reason == "rate read at start-up: restart the node with --ros-args -p rate:=3.0"
    assert node.get_parameter("rate").value == 1.0
    wrong_type = set_one("gain", "high")
    assert not wrong_type.successful and "must be a number" in wrong_type.reason
    live = set_one("gain", 4)
    assert live.successful and applied == [4.0] and node.get_parameter("gain").value == 4

    future = client.describe_parameters(["rate"])
    assert ros_graph.wait_for(future.done, 10.0)
    descriptor = future.result().descriptors[0]
    assert descriptor.description == "playback speed" and descriptor.additional_constraints.startswith("rate must be")
