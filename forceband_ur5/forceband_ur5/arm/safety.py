"""Safety layer between the policy and any Arm: every target is clipped into the workspace box and
rate-limited to the speed and acceleration limits; a command stream older than the watchdog stops the arm."""
import math
from dataclasses import dataclass, fields

import numpy as np

from forceband_ur5.arm.interface import Arm, ArmError, ArmHealth


@dataclass(frozen=True)
class SafetyLimits:
    workspace_min_m: tuple = (0.25, -0.40, 0.02)
    workspace_max_m: tuple = (0.75, 0.50, 0.45)
    max_speed_m_s: float = 0.5
    max_accel_m_s2: float = 2.5
    watchdog_s: float = 0.1

    def __post_init__(self):
        low, high = np.asarray(self.workspace_min_m, float), np.asarray(self.workspace_max_m, float)
        if low.shape != (3,) or high.shape != (3,) or not np.all(low < high):
            raise ValueError(f"workspace box needs three min < max values, got {self.workspace_min_m} and "
                             f"{self.workspace_max_m}")
        for name in ("max_speed_m_s", "max_accel_m_s2", "watchdog_s"):
            value = getattr(self, name)
            if not math.isfinite(value) or value <= 0:
                raise ValueError(f"{name} must be positive, got {value}")


SAFETY_FIELDS = tuple(item.name for item in fields(SafetyLimits))


class SafeArm:
    """Wraps an Arm; `command(pose, now)` records the newest target, `tick(now, period)` streams it."""

    def __init__(self, arm: Arm, limits: SafetyLimits):
        self.arm = arm
        self.limits = limits
        self._target = None
        self._target_time = None
        self._position = None
        self._velocity = np.zeros(3)
        self.stopped = True
        self.last_message = ""

    def command(self, pose, now: float) -> None:
        pose = np.asarray(pose, dtype=float)
        if pose.shape != (6,) or not np.all(np.isfinite(pose)):
            raise ValueError(f"arm target must be 6 finite numbers [x y z rx ry rz], got {pose.tolist()}")
        clipped = pose.copy()
        clipped[:3] = np.clip(pose[:3], self.limits.workspace_min_m, self.limits.workspace_max_m)
        if not np.allclose(clipped, pose):
            self.last_message = (f"target {np.round(pose[:3], 3).tolist()} outside the workspace box: clipped to "
                                 f"{np.round(clipped[:3], 3).tolist()}")
        self._target = clipped
        self._target_time = now

    def _next_setpoint(self, period_s: float) -> np.ndarray:
        """Move the streamed set-point towards the target within the speed and acceleration limits."""
        if self._position is None:
            self._position = np.asarray(self.arm.tcp_pose()[:3], dtype=float)
            self._velocity = np.zeros(3)
        error = self._target[:3] - self._position
        distance = float(np.linalg.norm(error))
        speed = min(self.limits.max_speed_m_s, distance / period_s,
                    math.sqrt(2.0 * self.limits.max_accel_m_s2 * distance))
        wanted = error / distance * speed if distance > 1e-9 else np.zeros(3)
        change = wanted - self._velocity
        max_change = self.limits.max_accel_m_s2 * period_s
        if np.linalg.norm(change) > max_change:
            change *= max_change / np.linalg.norm(change)
        self._velocity = self._velocity + change
        self._position = self._position + self._velocity * period_s
        return np.concatenate([self._position, self._target[3:]])

    def tick(self, now: float, period_s: float) -> ArmHealth:
        health = self.arm.health()
        if not health.ok:
            self._halt()
            return health
        if self._target is None:
            return ArmHealth(True, "waiting for the first target")
        if now - self._target_time > self.limits.watchdog_s:
            if not self.stopped:
                self._halt()
                self.last_message = (f"no target for {now - self._target_time:.3f} s (watchdog "
                                     f"{self.limits.watchdog_s} s): arm stopped until targets arrive again")
            return ArmHealth(True, self.last_message)
        if self.stopped:
            self.last_message = ""
        try:
            self.arm.servo(self._next_setpoint(period_s), period_s)
        except ArmError as error:
            self._halt()
            return ArmHealth(False, str(error))
        self.stopped = False
        return ArmHealth(True, self.last_message or "streaming")

    def _halt(self) -> None:
        if not self.stopped:
            try:
                self.arm.stop()
            except ArmError:
                pass
        self.stopped = True
        self._position = None
        self._velocity = np.zeros(3)
