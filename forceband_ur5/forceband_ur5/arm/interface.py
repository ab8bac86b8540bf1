"""What the arm node needs from an arm. Poses are UR poses: [x, y, z, rx, ry, rz] (metres, rotation vector)."""
import abc
from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation


class ArmError(RuntimeError):
    """The arm cannot execute motion; the message says why and what to do."""


@dataclass(frozen=True)
class ArmHealth:
    ok: bool
    message: str


class Arm(abc.ABC):
    @abc.abstractmethod
    def servo(self, pose, period_s: float) -> None:
        """Stream one servo target; called at the control rate."""

    @abc.abstractmethod
    def stop(self) -> None:
        """Decelerate to a stop and leave servo mode."""

    @abc.abstractmethod
    def tcp_pose(self) -> np.ndarray:
        """Measured TCP pose."""

    @abc.abstractmethod
    def joint_positions(self) -> np.ndarray:
        """Measured joint angles (rad), base to wrist 3."""

    @abc.abstractmethod
    def health(self) -> ArmHealth:
        """Protective/emergency stop and connection state."""

    def close(self) -> None:
        self.stop()


def pose_from_action(position_m, rotation_6d) -> np.ndarray:
    """Policy action (position + continuous 6-D rotation, the first two matrix columns) -> UR pose.
    Gram-Schmidt makes any 6-D vector a proper rotation (Zhou et al. 2019)."""
    a = np.asarray(rotation_6d[:3], dtype=float)
    b = np.asarray(rotation_6d[3:], dtype=float)
    if not (np.all(np.isfinite(a)) and np.all(np.isfinite(b))) or np.linalg.norm(a) < 1e-9:
        raise ValueError(f"rotation_6d {list(rotation_6d)} is not a rotation (zero or non-finite first column)")
    x = a / np.linalg.norm(a)
    b = b - np.dot(x, b) * x
    if np.linalg.norm(b) < 1e-9:
        raise ValueError(f"rotation_6d {list(rotation_6d)} has parallel columns")
    y = b / np.linalg.norm(b)
    matrix = np.column_stack([x, y, np.cross(x, y)])
    return np.concatenate([np.asarray(position_m, dtype=float), Rotation.from_matrix(matrix).as_rotvec()])
