"""The live policy loop behind policy_node, ROS-free: the newest inputs with their arrival times, policy time,
chunk requests in a worker thread, and the hold rules for bad input.

Every tick (the arm's rate) gives the action to publish: the ChunkExecutor's at the current policy time.
Policy time advances with the clock only while the policy runs: it stands still while the force controller
pauses the policy (the pre-grasp handshake), while the first chunk is being computed, and while an input is
bad; then the last action is held (never a non-finite one) and `reason` says why:
  an input never received or older than its timeout (image, TCP pose, gripper state, grip force, object poses),
  a non-finite value in one, a gripper fault, an object the policy was not trained on, a PolicyError.
A re-plan is computed in a worker thread from a snapshot of the inputs taken at its policy time, so
publishing never waits for inference; the executor keeps playing the current chunk meanwhile.
"""
import collections
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

import numpy as np

from forceband_driver.schema import TARGET_NAME
from forceband_policy.observation import robot_observation
from forceband_policy.runtime import ChunkExecutor, PolicyError


@dataclass(frozen=True)
class Timeouts:
    image_s: float = 0.5
    pose_s: float = 0.2
    gripper_s: float = 0.5
    force_s: float = 0.2
    objects_s: float = 0.5


@dataclass
class Stamped:
    value: object
    received_s: float


@dataclass
class Inputs:
    """The newest value of each input (None until received). frame: a callable returning the decoded RGB frame
    (decoding waits for the worker thread); objects: {name: pose (4, 4) in the scene frame}."""
    frame: Stamped = None
    tcp_pose_base: Stamped = None
    aperture: Stamped = None
    gripper_fault: str = ""
    grip_force_n: Stamped = None
    objects: Stamped = None
    paused: bool = False


class LivePolicy:
    def __init__(self, runner, scene, object_name: str = "", timeouts: Timeouts = Timeouts(),
                 temporal_ensemble_coeff: float = None, clock=time.monotonic):
        self.runner = runner
        self.scene = scene
        self.object_name = object_name
        self.timeouts = timeouts
        self.clock = clock
        self.inputs = Inputs()
        self.executor = ChunkExecutor(runner, temporal_ensemble_coeff=temporal_ensemble_coeff)
        self.policy_time_s = 0.0
        self.chunks = 0
        self.reason = "waiting for the first observation"
        self.last_action = None
        self._last_tick_s = None
        self._worker = ThreadPoolExecutor(max_workers=1, thread_name_prefix="policy-inference")
        self._pending = None
        self._lock = threading.Lock()
        self._retry_after_s = -np.inf
        self._failure = None
        self._was_running = False
        self._chunk_image_s = None
        self.replan_latencies_s = collections.deque(maxlen=1000)
        """Image arrival -> the first action of the chunk computed from it, per re-plan (newest last)."""

    def close(self):
        self._worker.shutdown(wait=True, cancel_futures=True)

    @property
    def running(self) -> bool:
        return self._was_running

    def _problem(self, now_s: float):
        """Why the inputs cannot be used now, or None."""
        inputs, limits = self.inputs, self.timeouts
        for name, item, limit in (("camera image", inputs.frame, limits.image_s),
                                  ("TCP pose", inputs.tcp_pose_base, limits.pose_s),
                                  ("gripper state", inputs.aperture, limits.gripper_s),
                                  ("grip force", inputs.grip_force_n, limits.force_s),
                                  ("object poses", inputs.objects, limits.objects_s)):
            if item is None:
                return f"no {name} received yet"
            age = now_s - item.received_s
            if age > limit:
                return f"{name} is stale ({age:.2f} s old, limit {limit:.2f} s)"
        if inputs.gripper_fault:
            return f"gripper fault: {inputs.gripper_fault}"
        for name, value in (("TCP pose", inputs.tcp_pose_base.value), ("gripper aperture", inputs.aperture.value),
                            ("grip force", inputs.grip_force_n.value)):
            if not np.isfinite(value).all():
                return f"the {name} is not finite"
        name = self.tracked_object()
        if name is None:
            return f"the object poses name no object besides {TARGET_NAME!r}" + (
                f" (looking for {self.object_name!r})" if self.object_name else "")
        if self.runner.objects and name not in self.runner.objects:
            return f"object {name!r} is not one the policy was trained on ({', '.join(self.runner.objects)})"
        for entity in (name, TARGET_NAME):
            pose = inputs.objects.value.get(entity)
            if pose is None:
                return f"the object poses do not report {entity!r}"
            if not np.isfinite(pose).all():
                return f"the {entity} pose is not finite"
        return None

    def tracked_object(self):
        objects = self.inputs.objects.value if self.inputs.objects is not None else {}
        if self.object_name:
            return self.object_name if self.object_name in objects else None
        names = [n for n in objects if n != TARGET_NAME]
        return names[0] if len(names) == 1 else None

    def _snapshot(self):
        inputs = self.inputs
        name = self.tracked_object()
        return (inputs.frame.received_s, inputs.frame.value, inputs.tcp_pose_base.value, float(inputs.aperture.value),
                float(inputs.grip_force_n.value), name, inputs.objects.value[name], inputs.objects.value[TARGET_NAME])

    def _infer(self, snapshot, policy_time_s, past_state):
        received_s, frame, tcp, aperture, force, name, object_pose, target_pose = snapshot
        image, tokens, state = robot_observation(frame(), self.scene, tcp, aperture, force, name, object_pose,
                                                 target_pose)
        return self.runner.predict_chunk(image, tokens, state, past_state), policy_time_s, state, received_s

    def _collect(self, now_s: float):
        if self._pending is None or not self._pending.done():
            return
        future, self._pending = self._pending, None
        try:
            chunk, policy_time_s, state, self._chunk_image_s = future.result()
            self.executor.add_chunk(chunk, policy_time_s, state)
            self.chunks += 1
            self._failure = None
        except (PolicyError, ValueError) as error:   # ValueError: an undecodable image or a bad observation
            self._failure = f"policy error: {error}"
            self._retry_after_s = now_s + 1.0 / self.runner.fps

    def _request(self):
        if self._pending is None:
            self._pending = self._worker.submit(self._infer, self._snapshot(), self.policy_time_s,
                                                self.executor.past_state(self.policy_time_s))

    def _hold(self, reason):
        self.reason = reason
        self._was_running = False
        return self.last_action

    def tick(self, now_s: float = None):
        """-> the action (11,) to publish now (the last one while holding), or None before the first chunk."""
        now_s = self.clock() if now_s is None else now_s
        elapsed = 0.0 if self._last_tick_s is None else max(0.0, now_s - self._last_tick_s)
        self._last_tick_s = now_s
        self._collect(now_s)
        problem = self._problem(now_s)
        if problem is not None:
            return self._hold(problem)
        if self._failure is not None:
            if now_s >= self._retry_after_s:
                self._request()
            return self._hold(self._failure)
        if self.inputs.paused:
            return self._hold(None)
        if self.chunks == 0:
            self._request()
            return self._hold("computing the first chunk")
        if self._was_running:
            self.policy_time_s += elapsed
        self.reason = None
        self._was_running = True
        if self.executor.needs_chunk(self.policy_time_s):
            self._request()
        try:
            self.last_action = self.executor.action_at(self.policy_time_s)
        except PolicyError as error:
            return self._hold(f"policy error: {error}")
        if self._chunk_image_s is not None:
            self.replan_latencies_s.append(now_s - self._chunk_image_s)
            self._chunk_image_s = None
        return self.last_action
