"""The pick-squeeze-place task's layout: where the object stands and where it goes, in the scene frame.

The scene frame is the table (origin on the table surface, z up, x away from the person or the robot base,
y to their left); the synthetic scene puts the UR5 base at its origin (T_base_scene = identity in
config/sim_scene.yaml) and the demonstrator stands where the robot stands. One function draws a trial's layout
for the synthetic demonstrator (subject/demonstration.py) and for the simulated robot world, so the policy is
evaluated on the placements it was shown.

Ranges: the object stands within comfortable reach of both a seated person and the UR5 (0.35-0.55 m in front,
+-0.15 m sideways; the UR5 reaches 0.85 m); its yaw is within +-60 deg of facing the person, the range a
top-down pinch covers by turning the wrist (a box is symmetric under a half turn, so this covers every grasp of
it up to +-30 deg of reorientation); the target is 0.2-0.3 m from the object in any direction that keeps it
inside the reachable table area (TARGET_X_RANGE_M x TARGET_Y_RANGE_M).
"""
from dataclasses import dataclass

import numpy as np

TASK_NAME = "pick_squeeze_place"
"""The task's name in session metadata (SessionMetadata.task) and episode tables."""

OBJECT_X_RANGE_M = (0.35, 0.55)
OBJECT_Y_RANGE_M = (-0.15, 0.15)
OBJECT_YAW_RANGE_RAD = (-np.pi / 3, np.pi / 3)
TARGET_DISTANCE_RANGE_M = (0.2, 0.3)
TARGET_X_RANGE_M = (0.3, 0.6)
TARGET_Y_RANGE_M = (-0.3, 0.3)
"""Where a target may lie: the table area the arm reaches with the object held top-down."""

GRASP_HEIGHT_M = 0.06
"""Height of the pinch point above the table in the top-down grasp (the robot world's TCP grasp height)."""

START_XY_M = (0.45, 0.0)
START_OFFSET_M = 0.04
START_HEIGHT_RANGE_M = (0.2, 0.25)
"""Where a demonstration starts (the pinch point above the middle of the object area, within START_OFFSET_M,
at a height in this range) and so where the robot starts (at the middle of it): a policy's first observation
must look like the demonstrations' first frames."""

_MAX_DRAWS = 1000


@dataclass(frozen=True)
class Placement:
    """One trial's layout: object position (x, y) and yaw on the table, and the place target (x, y)."""

    object_xy: tuple
    object_yaw: float
    target_xy: tuple

    def object_pose(self) -> np.ndarray:
        """4x4 pose of the object's base (on the table, z up, x along its grasp axis) in the scene frame."""
        return table_pose(self.object_xy, self.object_yaw)

    def target_pose(self) -> np.ndarray:
        """4x4 pose of the place target: on the table, yawed like the object (it is carried without turning)."""
        return table_pose(self.target_xy, self.object_yaw)


def table_pose(xy, yaw: float) -> np.ndarray:
    """4x4 pose standing on the table (z = 0) at xy, turned by yaw about the table normal."""
    pose = np.eye(4)
    c, s = np.cos(yaw), np.sin(yaw)
    pose[:2, :2] = [[c, -s], [s, c]]
    pose[:2, 3] = xy
    return pose


def draw_placement(rng: np.random.Generator) -> Placement:
    """A random reachable layout (seeded by rng)."""
    object_xy = np.array([rng.uniform(*OBJECT_X_RANGE_M), rng.uniform(*OBJECT_Y_RANGE_M)])
    yaw = float(rng.uniform(*OBJECT_YAW_RANGE_RAD))
    for _ in range(_MAX_DRAWS):
        heading = rng.uniform(-np.pi, np.pi)
        target = object_xy + rng.uniform(*TARGET_DISTANCE_RANGE_M) * np.array([np.cos(heading), np.sin(heading)])
        if TARGET_X_RANGE_M[0] <= target[0] <= TARGET_X_RANGE_M[1] and \
                TARGET_Y_RANGE_M[0] <= target[1] <= TARGET_Y_RANGE_M[1]:
            return Placement(tuple(float(v) for v in object_xy), yaw, tuple(float(v) for v in target))
    raise RuntimeError("no reachable target found; the task ranges in forceband_driver/task.py contradict")
