"""policy_node: the learned policy on the robot (it replaces forceband_ur5's scripted plan_player_node).

Inputs: the scene camera, the TCP pose, the gripper state, the fingertip grip force, the object poses and the
force controller's state (policy_paused). Output: EndEffectorAction at rate_hz (the arm's rate) from the
current chunk, receding horizon on policy time (forceband_policy.live). While an input is missing, stale or
not finite, or the object is one the policy was not trained on, the last safe action is held (nothing is
published before the first chunk) and /diagnostics says why.
"""
import cv2
import numpy as np
from geometry_msgs.msg import PoseStamped
from rclpy.node import Node
from scipy.spatial.transform import Rotation
from sensor_msgs.msg import CompressedImage

from forceband_driver.ros_common import (LATEST_QOS, DiagnosticsPublisher, ParameterError, ParameterSpec,
                                         config_file, declare_parameters, non_negative, positive, run_node)
from forceband_driver.schema import (TOPIC_CAMERA, TOPIC_EE_ACTION, TOPIC_FORCE_CONTROLLER_STATE, TOPIC_GRIP_FORCE,
                                     TOPIC_GRIPPER_STATE, TOPIC_OBJECT_POSES, TOPIC_TCP_POSE)
from forceband_msgs.msg import EndEffectorAction, ForceControllerState, GripForce, GripperState, ObjectPoses
from forceband_policy.live import LivePolicy, Stamped, Timeouts
from forceband_policy.observation import aperture_from_mm
from forceband_policy.runtime import NOISE_SCALE, NOISE_SCALE_RULE, valid_noise_scale

NODE_NAME = "policy_node"
POSE_FRAMES = {"": "base", "base": "base", "scene": "scene"}
"""header.frame_id of the TCP pose -> the scene.yaml frame it is in."""


def pose_matrix(pose) -> np.ndarray:
    """geometry_msgs/Pose -> (4, 4)."""
    matrix = np.eye(4)
    q = pose.orientation
    quaternion = np.array([q.x, q.y, q.z, q.w])
    matrix[:3, :3] = Rotation.from_quat(quaternion).as_matrix() if np.isfinite(quaternion).all() and \
        np.linalg.norm(quaternion) > 1e-9 else np.nan
    matrix[:3, 3] = (pose.position.x, pose.position.y, pose.position.z)
    return matrix


def decode_jpeg(data: bytes) -> np.ndarray:
    bgr = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
    if bgr is None:
        raise ValueError("the camera image could not be decoded")
    return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)


class PolicyNode(Node):
    def __init__(self, **kwargs):
        super().__init__(NODE_NAME, **kwargs)
        p = declare_parameters(self, (
            ParameterSpec("checkpoint", "", "policy checkpoint (forceband policy train --out)",
                          lambda v: bool(v.strip()), "checkpoint is required: -p checkpoint:=path/to/policy.pt"),
            ParameterSpec("variant", "", "refuse a checkpoint of another variant (force, continuous, binary; '' = any)",
                          lambda v: v in ("", "force", "continuous", "binary"), "variant must be '', force, "
                          "continuous or binary"),
            ParameterSpec("scene", "", "scene.yaml (camera, T_base_scene); '' = the synthetic setup's "
                          "(forceband_driver/config/sim_scene.yaml)"),
            ParameterSpec("object", "", "object to manipulate ('' = the one object besides 'target' in the poses)"),
            ParameterSpec("rate_hz", 125.0, "EndEffectorAction rate (the arm's servo rate)", positive,
                          "rate_hz must be positive"),
            ParameterSpec("image_timeout_s", 0.5, "hold when the newest camera image is older", positive,
                          "image_timeout_s must be positive"),
            ParameterSpec("pose_timeout_s", 0.2, "hold when the newest TCP pose is older", positive,
                          "pose_timeout_s must be positive"),
            ParameterSpec("gripper_timeout_s", 0.5, "hold when the newest gripper state is older", positive,
                          "gripper_timeout_s must be positive"),
            ParameterSpec("force_timeout_s", 0.2, "hold when the newest grip force is older", positive,
                          "force_timeout_s must be positive"),
            ParameterSpec("objects_timeout_s", 0.5, "hold when the newest object poses are older", positive,
                          "objects_timeout_s must be positive"),
            ParameterSpec("temporal_ensemble_coeff", -1.0,
                          "ACT temporal ensembling weight exp(-m i); < 0 = the newest chunk alone"),
            ParameterSpec("noise_scale", NOISE_SCALE, "scale of the flow's starting noise: 0 integrates from its "
                          "centre (one deterministic chunk), 1 samples the learned distribution",
                          valid_noise_scale, NOISE_SCALE_RULE),
            ParameterSpec("threads", 1, "torch CPU threads for inference", lambda v: v >= 1, "threads must be >= 1"),
            ParameterSpec("seed", 0, "seed of the flow-matching noise (no effect at noise_scale 0)"),
            ParameterSpec("diagnostics_period_s", 1.0, "how often the status goes to /diagnostics", non_negative,
                          "diagnostics_period_s must be >= 0"),
        ))
        import torch

        from forceband_policy.checkpoint import CheckpointError
        from forceband_policy.runtime import PolicyRunner
        from forceband_retarget.scene import Scene

        torch.set_num_threads(p["threads"])
        try:
            self.runner = PolicyRunner(p["checkpoint"], variant=p["variant"] or None, seed=p["seed"],
                                       noise_scale=p["noise_scale"])
        except CheckpointError as error:
            raise ParameterError(f"parameter checkpoint={p['checkpoint']!r} rejected: {error}") from None
        if p["object"] and self.runner.objects and p["object"] not in self.runner.objects:
            raise ParameterError(f"parameter object={p['object']!r} rejected: the policy was trained on "
                                 f"{self.runner.objects} only")
        self.scene = Scene.load(p["scene"] or config_file("forceband_driver", "sim_scene"))
        try:
            self.runner.check_scene(self.scene.T_base_scene)
        except CheckpointError as error:
            raise ParameterError(f"parameter scene={p['scene']!r} rejected: {error}") from None
        coefficient = p["temporal_ensemble_coeff"]
        self.live = LivePolicy(self.runner, self.scene, p["object"],
                               Timeouts(p["image_timeout_s"], p["pose_timeout_s"], p["gripper_timeout_s"],
                                        p["force_timeout_s"], p["objects_timeout_s"]),
                               coefficient if coefficient >= 0 else None)
        self.published = 0
        self._last_reason = "starting"
        self._diagnostics = DiagnosticsPublisher(self, f"policy {self.runner.variant}")
        self._publisher = self.create_publisher(EndEffectorAction, TOPIC_EE_ACTION, 10)
        self.create_subscription(CompressedImage, TOPIC_CAMERA, self._on_image, LATEST_QOS)
        self.create_subscription(PoseStamped, TOPIC_TCP_POSE, self._on_pose, LATEST_QOS)
        self.create_subscription(GripperState, TOPIC_GRIPPER_STATE, self._on_gripper, LATEST_QOS)
        self.create_subscription(GripForce, TOPIC_GRIP_FORCE, self._on_force, LATEST_QOS)
        self.create_subscription(ObjectPoses, TOPIC_OBJECT_POSES, self._on_objects, LATEST_QOS)
        self.create_subscription(ForceControllerState, TOPIC_FORCE_CONTROLLER_STATE, self._on_state, LATEST_QOS)
        self.create_timer(1.0 / p["rate_hz"], self._tick)
        if p["diagnostics_period_s"] > 0:
            self.create_timer(p["diagnostics_period_s"], self._report)
        self.get_logger().info(f"{self.runner.variant} policy, {self.runner.fps} fps, chunks of "
                               f"{self.runner.chunk_size}, re-planning every {self.runner.n_action_steps} steps")

    def _now(self) -> float:
        return self.live.clock()

    def _on_image(self, msg: CompressedImage):
        data = bytes(msg.data)
        self.live.inputs.frame = Stamped(lambda: decode_jpeg(data), self._now())

    def _on_pose(self, msg: PoseStamped):
        frame = POSE_FRAMES.get(msg.header.frame_id)
        pose = pose_matrix(msg.pose)
        if frame is None:
            pose = np.full((4, 4), np.nan)
            self.get_logger().error(f"TCP pose in unknown frame {msg.header.frame_id!r}", throttle_duration_sec=5.0)
        elif frame == "scene":
            pose = self.scene.move_poses(pose, "scene", "base")
        self.live.inputs.tcp_pose_base = Stamped(pose, self._now())

    def _on_gripper(self, msg: GripperState):
        aperture = aperture_from_mm(msg.aperture_mm) if np.isfinite(msg.aperture_mm) else np.nan
        self.live.inputs.aperture = Stamped(np.float64(aperture), self._now())
        self.live.inputs.gripper_fault = msg.fault

    def _on_force(self, msg: GripForce):
        self.live.inputs.grip_force_n = Stamped(np.float64(msg.grip_force_n), self._now())

    def _on_objects(self, msg: ObjectPoses):
        from forceband_retarget.pipeline import KEYPOINT_FRAMES

        frame = KEYPOINT_FRAMES.get(msg.header.frame_id or "scene")
        poses = {}
        for item in msg.objects:
            pose = pose_matrix(item.pose)
            poses[item.name] = self.scene.move_poses(pose, frame, "scene") if frame else np.full((4, 4), np.nan)
        self.live.inputs.objects = Stamped(poses, self._now())

    def _on_state(self, msg: ForceControllerState):
        self.live.inputs.paused = bool(msg.policy_paused)

    def _tick(self):
        action = self.live.tick()
        if action is not None and np.isfinite(action).all():
            msg = EndEffectorAction(position_m=[float(v) for v in action[0:3]],
                                    rotation_6d=[float(v) for v in action[3:9]],
                                    aperture=float(action[9]), force_n=float(action[10]))
            msg.header.stamp = self.get_clock().now().to_msg()
            self._publisher.publish(msg)
            self.published += 1
        if self.live.reason != self._last_reason:
            self._last_reason = self.live.reason
            if self.live.reason:
                self.get_logger().warning(f"holding: {self.live.reason}", throttle_duration_sec=2.0)
            self._report()

    def _report(self):
        live = self.live
        if live.inputs.paused and live.reason is None:
            level, message = "ok", "paused by the force controller (pre-grasp): policy time stopped"
        elif live.reason is None:
            level, message = "ok", "running"
        elif live.chunks == 0 and live.reason == "computing the first chunk":
            level, message = "ok", live.reason
        else:
            level, message = ("error" if live.reason.startswith(("policy error", "object")) else "warn"), \
                f"holding the last action: {live.reason}"
        self._diagnostics.publish([("policy", level, message, {
            "variant": self.runner.variant, "policy_time_s": f"{live.policy_time_s:.2f}", "chunks": live.chunks,
            "published": self.published, "object": live.tracked_object() or "",
            "replan_latency_ms": f"{1e3 * live.replan_latencies_s[-1]:.1f}" if live.replan_latencies_s else ""})])

    def destroy_node(self):
        self.live.close()
        return super().destroy_node()


def main(args=None) -> int:
    from forceband_retarget.scene import SceneError

    return run_node(PolicyNode, "forceband_policy", NODE_NAME, args, user_errors=(SceneError,))
