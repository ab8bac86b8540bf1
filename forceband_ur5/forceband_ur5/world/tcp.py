"""Kinematic UR5 tool centre point: follows a position target under the arm's speed and acceleration limits.

The pick-squeeze-place task is top-down, so orientation is carried (as the policy's 6-D rotation) but not
integrated; the position dynamics are what load the grasp (inertial force m*a on the object)."""
import numpy as np

UR5_TCP_SPEED_LIMIT_M_S = 1.0
"""UR5 maximum tool speed (UR5 technical specification: ~1 m/s)."""
UR5_TCP_ACCEL_LIMIT_M_S2 = 2.5
"""Tool acceleration limit of the safety configuration used here (the UR default limits allow more)."""


class KinematicTcp:
    def __init__(self, position_m, speed_limit=UR5_TCP_SPEED_LIMIT_M_S, accel_limit=UR5_TCP_ACCEL_LIMIT_M_S2):
        self.position = np.asarray(position_m, dtype=float).copy()
        self.velocity = np.zeros(3)
        self.acceleration = np.zeros(3)
        self.rotation_6d = np.array([1.0, 0.0, 0.0, 0.0, 1.0, 0.0])
        self.target = self.position.copy()
        self.speed_limit = speed_limit
        self.accel_limit = accel_limit

    def step(self, dt: float) -> None:
        """Velocity that would reach the target this step, clipped to the speed limit, reached within the
        acceleration limit and slowed so the arm can still stop at the target (v^2 <= 2 a d)."""
        error = self.target - self.position
        distance = float(np.linalg.norm(error))
        stopping_speed = np.sqrt(2.0 * self.accel_limit * distance)
        wanted_speed = min(distance / dt, self.speed_limit, stopping_speed)
        wanted = error / distance * wanted_speed if distance > 1e-9 else np.zeros(3)
        delta = wanted - self.velocity
        max_delta = self.accel_limit * dt
        delta_norm = float(np.linalg.norm(delta))
        if delta_norm > max_delta:
            delta *= max_delta / delta_norm
        self.acceleration = delta / dt
        self.velocity = self.velocity + delta
        self.position = self.position + self.velocity * dt
