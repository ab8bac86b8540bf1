"""policy_node on real topics: a probe node plays the robot (camera, TCP pose, gripper, grip force, object poses,
force controller state) and listens to the actions and /diagnostics."""
import pathlib
import threading

import cv2
import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseStamped
from rclpy.parameter import Parameter
from scipy.spatial.transform import Rotation
from sensor_msgs.msg import CompressedImage

from forceband_driver.schema import (TOPIC_CAMERA, TOPIC_DIAGNOSTICS, TOPIC_EE_ACTION, TOPIC_FORCE_CONTROLLER_STATE,
                                     TOPIC_GRIP_FORCE, TOPIC_GRIPPER_STATE, TOPIC_OBJECT_POSES, TOPIC_TCP_POSE)
from forceband_msgs.msg import (EndEffectorAction, ForceControllerState, GripForce, GripperState, ObjectPose,
                                ObjectPoses)
from forceband_policy.nodes.policy_node import PolicyNode

TOP_DOWN = Rotation.from_matrix(np.diag([1.0, -1.0, -1.0])).as_quat()


def _pose(msg, position, quaternion=(0.0, 0.0, 0.0, 1.0)):
    msg.position.x, msg.position.y, msg.position.z = (float(v) for v in position)
    msg.orientation.x, msg.orientation.y, msg.orientation.z, msg.orientation.w = (float(v) for v in quaternion)
    return msg


class Robot:
    """Publishes every input of the policy at 30 Hz from a timer; what it sends can be changed mid-test."""

    def __init__(self, node):
        self.node = node
        self.camera = True
        self.force_n = 0.0
        self.object_name = "ketchup"
        self.paused = False
        self.actions = []
        self.statuses = []
        self.lock = threading.Lock()
        ok, jpeg = cv2.imencode(".jpg", np.full((240, 320, 3), 120, np.uint8))
        self.jpeg = jpeg.tobytes()
        self.publishers = {topic: node.create_publisher(kind, topic, 10) for topic, kind in (
            (TOPIC_CAMERA, CompressedImage), (TOPIC_TCP_POSE, PoseStamped), (TOPIC_GRIPPER_STATE, GripperState),
            (TOPIC_GRIP_FORCE, GripForce), (TOPIC_OBJECT_POSES, ObjectPoses),
            (TOPIC_FORCE_CONTROLLER_STATE, ForceControllerState))}
        node.create_subscription(EndEffectorAction, TOPIC_EE_ACTION, self._on_action, 100)
        node.create_subscription(DiagnosticArray, TOPIC_DIAGNOSTICS, self._on_diagnostics, 100)
        node.create_timer(1.0 / 30.0, self._publish)

    def _on_action(self, msg):
        with self.lock:
            self.actions.append(np.array([*msg.position_m, *msg.rotation_6d, msg.aperture, msg.force_n]))

    def _on_diagnostics(self, msg):
        self.statuses += [s.message for s in msg.status if s.name.startswith("policy_node")]

    def _publish(self):
        stamp = self.node.get_clock().now().to_msg()
        if self.camera:
            image = CompressedImage(format="jpeg", data=self.jpeg)
            image.header.stamp = stamp
            self.publishers[TOPIC_CAMERA].publish(image)
        pose = PoseStamped()
        pose.header.frame_id = "base"
        _pose(pose.pose, (0.45, 0.0, 0.2), TOP_DOWN)
        self.publishers[TOPIC_TCP_POSE].publish(pose)
        self.publishers[TOPIC_GRIPPER_STATE].publish(GripperState(activated=True, aperture_mm=85.0))
        self.publishers[TOPIC_GRIP_FORCE].publish(GripForce(grip_force_n=float(self.force_n)))
        poses = ObjectPoses(source="synthetic", objects=[
            ObjectPose(name=self.object_name, pose=_pose(ObjectPose().pose, (0.45, 0.1, 0.0)), confidence=1.0),
            ObjectPose(name="target", pose=_pose(ObjectPose().pose, (0.45, -0.15, 0.0)), confidence=1.0)])
        poses.header.frame_id = "scene"
        self.publishers[TOPIC_OBJECT_POSES].publish(poses)
        self.publishers[TOPIC_FORCE_CONTROLLER_STATE].publish(ForceControllerState(policy_paused=self.paused))

    def count(self):
        with self.lock:
            return len(self.actions)

    def since(self, start):
        with self.lock:
            return np.array(self.actions[start:])


@pytest.fixture
def running(ros_graph, tiny_checkpoint):
    robot = Robot(ros_graph.node("robot_probe"))
    node = ros_graph.add(PolicyNode(context=ros_graph.context, parameter_overrides=[
        Parameter("checkpoint", value=str(tiny_checkpoint)), Parameter("diagnostics_period_s", value=0.2),
        Parameter("image_timeout_s", value=1.0), Parameter("force_timeout_s", value=1.0),
        Parameter("pose_timeout_s", value=1.0)]))
    assert ros_graph.wait_for(lambda: robot.count() > 50, 20.0), robot.statuses[-3:]
    return ros_graph, robot, node


def _wait_status(graph, robot, text, timeout_s=10.0):
    return graph.wait_for(lambda: any(text in s for s in robot.statuses[-3:]), timeout_s)


def test_publishes_finite_actions_and_stops_policy_time_while_paused(running):
    graph, robot, node = running
    assert np.isfinite(robot.since(0)).all()
    assert node.live.chunks >= 1 and _wait_status(graph, robot, "running")
    robot.paused = True
    assert _wait_status(graph, robot, "paused by the force controller")
    frozen = node.live.policy_time_s
    start = robot.count()
    assert graph.wait_for(lambda: robot.count() > start + 60, 10.0)
    held = robot.since(start)
    assert node.live.policy_time_s == frozen
    np.testing.assert_array_equal(held, np.broadcast_to(held[-1], held.shape))    # the same action throughout
    robot.paused = False
    assert graph.wait_for(lambda: node.live.policy_time_s > frozen + 0.3, 10.0)
    assert np.isfinite(robot.since(0)).all()


@pytest.mark.parametrize("fault, status", [
    ("nan_force", "the grip force is not finite"),
    ("no_camera", "camera image is stale"),
    ("unknown_object", "object 'mustard' is not one the policy was trained on"),
])
def test_bad_input_holds_the_last_action_and_says_why(running, fault, status):
    graph, robot, node = running
    if fault == "nan_force":
        robot.force_n = float("nan")
    elif fault == "no_camera":
        robot.camera = False
    else:
        robot.object_name = "mustard"
    assert _wait_status(graph, robot, status), robot.statuses[-3:]
    frozen = node.live.policy_time_s
    start = robot.count()
    assert graph.wait_for(lambda: robot.count() > start + 30, 10.0)
    held = robot.since(start)
    assert np.isfinite(held).all() and node.live.policy_time_s == frozen
    np.testing.assert_array_equal(held, np.broadcast_to(held[-1], held.shape))
    robot.force_n, robot.camera, robot.object_name = 0.0, True, "ketchup"
    assert _wait_status(graph, robot, "running")


def test_a_checkpoint_of_another_variant_is_refused(ros_graph, tiny_checkpoint):
    from forceband_driver.ros_common import ParameterError

    with pytest.raises(ParameterError, match="'force' policy, but a 'binary' policy is asked for"):
        PolicyNode(context=ros_graph.context, parameter_overrides=[
            Parameter("checkpoint", value=str(tiny_checkpoint)), Parameter("variant", value="binary")])


def test_the_noise_scale_reaches_the_runner_and_a_negative_one_is_refused(ros_graph, tiny_checkpoint):
    from forceband_driver.ros_common import ParameterError

    node = PolicyNode(context=ros_graph.context, parameter_overrides=[
        Parameter("checkpoint", value=str(tiny_checkpoint)), Parameter("noise_scale", value=0.25)])
    try:
        assert node.runner.noise_scale == 0.25
    finally:
        node.destroy_node()
    for bad in (-1.0, float("inf")):
        with pytest.raises(ParameterError, match="noise_scale must be a finite number >= 0"):
            PolicyNode(context=ros_graph.context, parameter_overrides=[
                Parameter("checkpoint", value=str(tiny_checkpoint)), Parameter("noise_scale", value=bad)])


def test_a_scene_turned_from_the_training_one_is_refused(ros_graph, tiny_checkpoint, tmp_path):
    """Tokens are read in the scene frame and the state in the base frame: a T_base_scene other than the
    training episodes' would turn every relation the policy learned."""
    import yaml

    from forceband_driver.ros_common import ParameterError, config_file

    scene = yaml.safe_load(config_file("forceband_driver", "sim_scene").read_text())
    scene["T_base_scene"] = [[0.0, -1.0, 0.0, 0.3], [1.0, 0.0, 0.0, 0.0], [0.0, 0.0, 1.0, 0.0], [0.0, 0.0, 0.0, 1.0]]
    turned = tmp_path / "scene.yaml"
    turned.write_text(yaml.safe_dump(scene))
    with pytest.raises(ParameterError, match="scene's T_base_scene is turned 90.0 deg from the one the policy's"):
        PolicyNode(context=ros_graph.context, parameter_overrides=[
            Parameter("checkpoint", value=str(tiny_checkpoint)), Parameter("scene", value=str(turned))])


def test_the_console_script_refuses_a_missing_checkpoint_with_exit_code_2(tmp_path):
    import subprocess
    import sys

    script = pathlib.Path(sys.prefix) / "bin" / "policy_node"
    done = subprocess.run([str(script), "--ros-args", "-p", f"checkpoint:={tmp_path / 'none.pt'}"],
                          capture_output=True, text=True, timeout=60)
    assert done.returncode == 2 and "does not exist; train one with `forceband policy train`" in done.stderr
