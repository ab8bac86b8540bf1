"""arm_node: executes the policy's end-effector targets (EndEffectorAction position + 6-D rotation) on a UR5,
streaming servoL at rate_hz through SafeArm (workspace box, speed/acceleration limits, watchdog); publishes the
measured TCP pose and joint states. backend: rtde (a real UR5 via ur_rtde) or sim (kinematic UR5)."""
import time

import numpy as np
from geometry_msgs.msg import PoseStamped
from rclpy.node import Node
from scipy.spatial.transform import Rotation
from sensor_msgs.msg import JointState

from forceband_driver.ros_common import (LATEST_QOS, DiagnosticsPublisher, ParameterError, ParameterSpec,
                                         declare_parameters, non_empty, positive, run_node)
from forceband_driver.schema import TOPIC_EE_ACTION
from forceband_msgs.msg import EndEffectorAction
from forceband_ur5.arm.interface import ArmError, pose_from_action
from forceband_ur5.arm.safety import SafeArm, SafetyLimits
from forceband_ur5.arm.sim_arm import JOINT_NAMES, SimArm
from forceband_ur5.topics import TOPIC_JOINT_STATES, TOPIC_TCP_POSE

NODE_NAME = "arm_node"


def _triple(value) -> bool:
    return len(value) == 3


class ArmNode(Node):
    def __init__(self, arm=None, **kwargs):
        """arm: an Arm to drive instead of the one the backend parameter builds (tests, embedding)."""
        super().__init__(NODE_NAME, **kwargs)
        defaults = SafetyLimits()
        p = declare_parameters(self, (
            ParameterSpec("backend", "sim", "rtde (a real UR5 through ur_rtde) or sim (kinematic UR5)",
                          lambda v: v in ("rtde", "sim"), "backend must be 'rtde' or 'sim'"),
            ParameterSpec("robot_ip", "192.168.1.102", "rtde only: the UR controller's address", non_empty,
                          "robot_ip must be the UR controller's address"),
            ParameterSpec("rate_hz", 125.0, "servoL streaming rate", lambda v: 10 <= v <= 500,
                          "rate_hz must be within 10..500 Hz (UR5 CB3 runs at 125 Hz, e-Series at 500 Hz)"),
            ParameterSpec("lookahead_time_s", 0.1, "servoL lookahead", lambda v: 0.03 <= v <= 0.2,
                          "lookahead_time_s must be within 0.03..0.2 s (ur_rtde servoL)"),
            ParameterSpec("servo_gain", 300.0, "servoL gain", lambda v: 100 <= v <= 2000,
                          "servo_gain must be within 100..2000 (ur_rtde servoL)"),
            ParameterSpec("workspace_min_m", list(defaults.workspace_min_m),
                          "workspace box corner in the base frame; targets are clipped into it", _triple,
                          "workspace_min_m must be [x, y, z] in metres"),
            ParameterSpec("workspace_max_m", list(defaults.workspace_max_m), "opposite workspace box corner",
                          _triple, "workspace_max_m must be [x, y, z] in metres"),
            ParameterSpec("max_speed_m_s", defaults.max_speed_m_s, "TCP speed limit of the streamed set-points",
                          positive, "max_speed_m_s must be positive"),
            ParameterSpec("max_accel_m_s2", defaults.max_accel_m_s2, "TCP acceleration limit", positive,
                          "max_accel_m_s2 must be positive"),
            ParameterSpec("watchdog_s", defaults.watchdog_s, "stop the arm when no target arrived for this long",
                          positive, "watchdog_s must be positive"),
        ))
        try:
            limits = SafetyLimits(tuple(p["workspace_min_m"]), tuple(p["workspace_max_m"]), float(p["max_speed_m_s"]),
                                  float(p["max_accel_m_s2"]), float(p["watchdog_s"]))
        except ValueError as error:
            raise ParameterError(str(error)) from error
        if arm is None:
            arm = self._make_arm(p)
        self.safe_arm = SafeArm(arm, limits)
        self._period = 1.0 / p["rate_hz"]
        self._diagnostics = DiagnosticsPublisher(self, f"ur5-{p['backend']}")
        self._pose_publisher = self.create_publisher(PoseStamped, TOPIC_TCP_POSE, 10)
        self._joint_publisher = self.create_publisher(JointState, TOPIC_JOINT_STATES, 10)
        self.create_subscription(EndEffectorAction, TOPIC_EE_ACTION, self._on_action, LATEST_QOS)
        self.create_timer(self._period, self._tick)
        self.health = None
        self._last_report = 0.0

    def _make_arm(self, p):
        if p["backend"] == "sim":
            return SimArm()
        from forceband_ur5.arm.rtde_arm import RtdeArm
        try:
            return RtdeArm(p["robot_ip"], p["rate_hz"], p["lookahead_time_s"], p["servo_gain"])
        except ArmError as error:
            raise ParameterError(str(error)) from error

    def _on_action(self, msg: EndEffectorAction) -> None:
        try:
            pose = pose_from_action(msg.position_m, msg.rotation_6d)
            self.safe_arm.command(pose, time.monotonic())
        except ValueError as error:
            self.get_logger().error(f"ignored an end-effector action: {error}", throttle_duration_sec=2.0)

    def _tick(self) -> None:
        self.health = self.safe_arm.tick(time.monotonic(), self._period)
        stamp = self.get_clock().now().to_msg()
        try:
            pose = self.safe_arm.arm.tcp_pose()
            joint_positions = np.asarray(self.safe_arm.arm.joint_positions())
        except ArmError as error:
            self.get_logger().error(str(error), throttle_duration_sec=2.0)
            return
        msg = PoseStamped()
        msg.header.stamp = stamp
        msg.header.frame_id = "base"
        msg.pose.position.x, msg.pose.position.y, msg.pose.position.z = (float(v) for v in pose[:3])
        x, y, z, w = Rotation.from_rotvec(pose[3:]).as_quat()
        msg.pose.orientation.x, msg.pose.orientation.y = float(x), float(y)
        msg.pose.orientation.z, msg.pose.orientation.w = float(z), float(w)
        self._pose_publisher.publish(msg)
        joints = JointState(name=list(JOINT_NAMES),
                            position=[float(v) for v in joint_positions])
        joints.header.stamp = stamp
        self._joint_publisher.publish(joints)
        now = time.monotonic()
        if not self.health.ok or now - self._last_report > 1.0:
            self._last_report = now
            level = "ok" if self.health.ok else "error"
            if not self.health.ok:
                self.get_logger().error(self.health.message, throttle_duration_sec=2.0)
            self._diagnostics.publish([("motion", level, self.health.message, {"stopped": self.safe_arm.stopped})])

    def destroy_node(self):
        try:
            self.safe_arm.arm.close()
        except ArmError as error:
            self.get_logger().error(f"closing the arm: {error}")
        return super().destroy_node()


def main(args=None) -> int:
    return run_node(ArmNode, "forceband_ur5", NODE_NAME, args)
