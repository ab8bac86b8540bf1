"""A learned policy closed-loop in the simulated world (sim_eval's learned rows).

Every control step sim_eval asks `action(tau, world)` at policy time tau; the ChunkExecutor (forceband_policy.
runtime) re-plans every n_action_steps at the policy's fps, and only then does the world render its camera and
build the observation (world/camera.py), so rendering costs one frame per re-plan. The checkpoint's actions are
in the base frame, clipped into the arm's workspace box as arm_node clips them; the world moves in the scene frame
(T_base_scene from sim_scene.yaml). A PolicyError (a non-finite or misshapen observation or output) holds the
last safe action, so nothing non-finite ever reaches the executor. The rollout video is the camera view at the
policy's fps with the policy's view beside it and a force bar (measured grip force, commanded f).
"""
import pathlib

import cv2
import numpy as np

from forceband_retarget.rotations import from_r6d, to_r6d
from forceband_ur5.arm.safety import SafetyLimits
from forceband_ur5.plans import EndEffectorAction
from forceband_ur5.world.camera import SimCamera

WORKSPACE = SafetyLimits()
"""The arm's workspace box (base frame); arm_node clips every target into it on the real arm, and so does this."""
POLICY_TIME_LIMIT_S = 12.0
"""Policy time a learned rollout gets (the synthetic demonstrations take about 9 s)."""
FORCE_BAR_MAX_N = 25.0
VIDEO_CODEC = "libx264"
_runners = {}
_cameras = []


def load_runner(checkpoint):
    """One PolicyRunner per checkpoint path for the whole evaluation (loading takes longer than a trial)."""
    from forceband_policy.runtime import PolicyRunner

    key = str(pathlib.Path(checkpoint).resolve())
    if key not in _runners:
        _runners[key] = PolicyRunner(checkpoint)
    return _runners[key]


def _camera() -> SimCamera:
    if not _cameras:
        _cameras.append(SimCamera())
    return _cameras[0]


class PolicyDriver:
    def __init__(self, checkpoint, world, seed: int = 0, video_path=None, duration_s: float = POLICY_TIME_LIMIT_S,
                 temporal_ensemble_coeff: float = None, noise_scale: float = None):
        """temporal_ensemble_coeff: ChunkExecutor's (None: the newest chunk alone); noise_scale: PolicyRunner's
        (None: its default)."""
        from forceband_policy.runtime import NOISE_SCALE, ChunkExecutor

        self.runner = load_runner(checkpoint)
        self.runner.generator.manual_seed(int(seed))
        self.runner.noise_scale = NOISE_SCALE if noise_scale is None else noise_scale
        self.executor = ChunkExecutor(self.runner, temporal_ensemble_coeff=temporal_ensemble_coeff)
        self.camera = _camera()
        self.runner.check_scene(self.camera.T_base_scene)
        self.T_scene_base = np.linalg.inv(self.camera.T_base_scene)
        self.duration_s = duration_s
        self.policy_errors = []
        self.chunks = 0
        self._last = None
        self._video = _Video(video_path, self.runner.fps) if video_path is not None else None
        self._last_image = np.zeros(self.runner.image_shape, np.uint8)

    def action(self, tau: float, world) -> EndEffectorAction:
        from forceband_policy.runtime import PolicyError

        try:
            if self.executor.needs_chunk(tau):
                observation = self.camera.observe(world, world.measured_grip_force())
                self._last_image = observation.image
                chunk = self.runner.predict_chunk(observation.image, observation.tokens, observation.state,
                                                  self.executor.past_state(tau))
                self.executor.add_chunk(chunk, tau, observation.state)
                self.chunks += 1
            action = self.executor.action_at(tau)
        except PolicyError as error:
            self.policy_errors.append(f"t={tau:.2f} s: {error}")
            return self._last if self._last is not None else _hold(world)
        pose_base = np.eye(4)
        pose_base[:3, 3] = np.clip(action[0:3], WORKSPACE.workspace_min_m, WORKSPACE.workspace_max_m)
        pose_base[:3, :3] = from_r6d(action[3:9])
        pose = self.T_scene_base @ pose_base
        self._last = EndEffectorAction(tuple(pose[:3, 3]), tuple(to_r6d(pose[:3, :3])), float(action[9]),
                                       float(action[10]))
        return self._last

    def on_step(self, world, action: EndEffectorAction, tau: float) -> None:
        if self._video is not None and self._video.due(world.time_s):
            self._video.add(self.camera.render(world), self._last_image, world, action, tau)

    def close(self) -> None:
        if self._video is not None:
            self._video.close()


def _hold(world) -> EndEffectorAction:
    """Where the TCP is, jaws open: the safe action before the policy's first."""
    return EndEffectorAction(tuple(world.tcp.position), tuple(world.tcp.rotation_6d), 1.0, 0.0)


class _Video:
    """mp4 (H.264 through PyAV) of the camera view | the policy's view, with a grip-force bar."""

    def __init__(self, path, fps: float):
        import av

        self.path = pathlib.Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.fps = float(fps)
        self._av = av
        self._container = av.open(str(self.path), mode="w")
        self._stream = None
        self._next_s = 0.0
        self._frames = 0

    def due(self, time_s: float) -> bool:
        return time_s >= self._next_s

    def add(self, frame_rgb, policy_view, world, action, tau) -> None:
        height, width = frame_rgb.shape[:2]
        view = cv2.resize(policy_view, (width, height), interpolation=cv2.INTER_NEAREST)
        bar = np.full((height, 60, 3), 245, np.uint8)
        measured = world.gripper.force_n
        for value, colour, x0 in ((measured, (30, 30, 30), 8), (action.force_n, (200, 40, 40), 34)):
            top = int(round(height - 20 - (height - 40) * min(max(value, 0.0), FORCE_BAR_MAX_N) / FORCE_BAR_MAX_N))
            cv2.rectangle(bar, (x0, top), (x0 + 18, height - 20), colour, -1)
        cv2.putText(bar, f"{measured:4.1f}N", (4, 14), cv2.FONT_HERSHEY_SIMPLEX, 0.35, (30, 30, 30), 1, cv2.LINE_AA)
        cv2.putText(bar, f"f {action.force_n:4.1f}", (4, height - 6), cv2.FONT_HERSHEY_SIMPLEX, 0.35, (200, 40, 40),
                    1, cv2.LINE_AA)
        image = np.ascontiguousarray(np.hstack([frame_rgb, view, bar]))
        cv2.putText(image, f"{world.obj.name}  t={world.time_s:4.1f}s  policy t={tau:4.1f}s", (6, 14),
                    cv2.FONT_HERSHEY_SIMPLEX, 0.4, (255, 255, 255), 1, cv2.LINE_AA)
        if self._stream is None:
            self._stream = self._container.add_stream(VIDEO_CODEC, rate=int(round(self.fps)), options={"crf": "23"})
            self._stream.width, self._stream.height = image.shape[1] // 2 * 2, image.shape[0] // 2 * 2
            self._stream.pix_fmt = "yuv420p"
        frame = self._av.VideoFrame.from_ndarray(image[:self._stream.height, :self._stream.width], format="rgb24")
        frame.pts = self._frames
        for packet in self._stream.encode(frame):
            self._container.mux(packet)
        self._frames += 1
        self._next_s += 1.0 / self.fps

    def close(self) -> None:
        if self._stream is not None:
            for packet in self._stream.encode():
                self._container.mux(packet)
        self._container.close()
