"""The pick-squeeze-place world: a kinematic UR5 TCP, a Robotiq 2F-85 and one Table-2 object on a table.

Layout and tracking
-------------------
* Frame: the scene frame (table surface at z = 0, forceband_driver/task.py). The synthetic scene puts the UR5
  base at its origin (T_base_scene = identity in forceband_driver/config/sim_scene.yaml), so the policy's
  base-frame actions drive the TCP here directly; `frames.scene_from_base` is the one conversion.
* Each trial draws its layout with forceband_driver.task.draw_placement, the distribution the synthetic
  demonstrator draws from: object position and yaw on the table, place target. The TCP starts at HOME_POSITION_M,
  top-down at yaw 0, whatever the layout, so a policy that ignores its observation goes to the wrong place.
* The object pose is reported as a tracker reports it (`reported_object_pose`): a per-trial bias (camera to
  table calibration, TRACKER_BIAS_SIGMA_M per axis and TRACKER_YAW_BIAS_SIGMA_RAD) plus per-frame jitter
  (TRACKER_JITTER_SIGMA_M, TRACKER_YAW_JITTER_SIGMA_RAD; an AprilTag at 0.7 m).

Contact and friction model (constants below)
--------------------------------------------
* The jaws close along the TCP's x axis (JAW_AXIS) and straddle the object across its grasp axis (the object
  frame's x, forceband_driver/task.py). When the TCP comes down to GRASP_HEIGHT_M above the object's base,
  within GRASP_ZONE_M horizontally, the fingers straddle the object - unless the jaw axis is turned more than
  YAW_TOLERANCE_RAD away from the grasp axis (a box is symmetric under a half turn: the angle is taken modulo
  pi), or the open aperture leaves less clearance per side than the TCP's offset from the object along the jaw
  axis: then a fingertip lands on the object and the grasp is MISSED.
* Between the jaws the object pushes back with its force-deformation curve (forceband_driver/objects.py); the
  gripper model (gripper.py) gives the jaw normal force F.
* Coulomb friction, two pads, static coefficient mu, kinetic 0.8*mu: the grasp holds while
  2*mu*F >= m*|g + a_tcp| (weight plus inertial load of the arm's acceleration). Otherwise the object slides
  down the pads with relative acceleration (m*|g + a| - 2*0.8*mu*F)/m. Sliding further than PAD_LENGTH_M
  takes it out of the grasp. On the table the base supports it: it is lifted only if the grip carries it.
  A held object turns with the TCP.
* An object leaving the grasp above DROP_HEIGHT_M falls freely: that is a DROP, and `release_cause` says how it
  left: SLIPPED (the grip could not carry it and it slid off the pads) or LET_GO (the jaws opened). The task
  has one grasp of a lifted object: once it has been off the table by DROP_HEIGHT_M, letting go places or drops
  it for good. Jaws
  that leave an object that never left the table (they straddled it and moved on without closing, or opened
  on it where it stood) leave it standing where it is, and it can be grasped again, as on a real table.
* A grip force above the object's crush_force_n marks it CRUSHED.
* The Paxini fingertip reading is F plus Gaussian noise (TrialConditions.sensor_noise_n).
"""
from dataclasses import dataclass

import numpy as np

from forceband_driver.objects import GraspObject
from forceband_driver.subject.constants import REST_APERTURE_M
from forceband_driver.task import GRASP_HEIGHT_M, START_HEIGHT_RANGE_M, START_XY_M, Placement, table_pose
from forceband_ur5.world.gripper import GripperModel
from forceband_ur5.world.tcp import KinematicTcp

GRAVITY_M_S2 = 9.81
GRASP_ZONE_M = 0.02
PAD_LENGTH_M = 0.02
DROP_HEIGHT_M = 0.01
KINETIC_FRICTION_RATIO = 0.8
PLACE_TOLERANCE_M = 0.03
LIFTED_HEIGHT_M = 0.05
MU_RANGE = (0.45, 0.75)
"""Rubber finger pads on plastic, cardboard and foil packaging."""
JAW_AXIS = 0
"""Column of the TCP rotation along which the jaws close (tool x; top-down at yaw 0 it is the scene's x)."""
SLIPPED = "slipped"
LET_GO = "let go"
"""PickPlaceWorld.release_cause of a lifted object that left the grasp."""
YAW_TOLERANCE_RAD = np.radians(15.0)
"""The open jaws clear an object turned by a up to the angle where its footprint across the jaws,
w cos a + d sin a, eats the ~15 mm pre-shape clearance: ~15 deg for the 40-70 mm deep Table-2 objects."""
HOME_POSITION_M = (*START_XY_M, sum(START_HEIGHT_RANGE_M) / 2)
"""Where every trial starts: where the demonstrations start (task.START_XY_M), above the middle of the object
range."""
START_APERTURE_MM = 1000.0 * REST_APERTURE_M
"""The jaws start at the demonstrator's resting hand opening, not fully open: a learned policy reads g = 1 as
the wide pre-shape a hand makes just before it closes on an object, so a fully open start looks like the moment
of the grasp to it (measured: its first chunk then dived to the table and asked for grip force within 0.2 s)."""
TRACKER_BIAS_SIGMA_M = 0.003
TRACKER_YAW_BIAS_SIGMA_RAD = np.radians(1.5)
TRACKER_JITTER_SIGMA_M = 0.001
TRACKER_YAW_JITTER_SIGMA_RAD = np.radians(0.5)
STIFFNESS_SCALE_SIGMA = 0.08
SENSOR_NOISE_N = 0.05
NOMINAL_PLACEMENT = Placement(object_xy=(0.45, 0.0), object_yaw=0.0, target_xy=(0.45, 0.30))
"""The fixed layout the world had before it was randomised (tests of the physics alone)."""


def wrap_half_turn(angle: float) -> float:
    """An angle between two axes of a half-turn-symmetric grasp, in [-pi/2, pi/2)."""
    return float((angle + np.pi / 2) % np.pi - np.pi / 2)


@dataclass(frozen=True)
class TrialConditions:
    """What varies between trials of one object besides the layout (seeded)."""
    mu: float
    stiffness_scale: float
    tracker_bias_m: tuple = (0.0, 0.0)
    tracker_yaw_bias_rad: float = 0.0
    sensor_noise_n: float = SENSOR_NOISE_N

    @classmethod
    def draw(cls, rng: np.random.Generator) -> "TrialConditions":
        return cls(
            mu=float(rng.uniform(*MU_RANGE)),
            stiffness_scale=float(np.clip(rng.normal(1.0, STIFFNESS_SCALE_SIGMA), 0.7, 1.3)),
            tracker_bias_m=tuple(float(v) for v in rng.normal(0.0, TRACKER_BIAS_SIGMA_M, 2)),
            tracker_yaw_bias_rad=float(rng.normal(0.0, TRACKER_YAW_BIAS_SIGMA_RAD)),
        )


class PickPlaceWorld:
    def __init__(self, obj: GraspObject, conditions: TrialConditions, rng: np.random.Generator,
                 placement: Placement = NOMINAL_PLACEMENT, start_position_m=HOME_POSITION_M,
                 start_aperture_mm: float = START_APERTURE_MM):
        self.obj = obj
        self.conditions = conditions
        self.rng = rng
        self.placement = placement
        self.object_xy = np.array(placement.object_xy, dtype=float)
        self.object_yaw = float(placement.object_yaw)
        self.target_xy = np.array(placement.target_xy, dtype=float)
        self.object_z = 0.0
        self.tcp = KinematicTcp(start_position_m)
        self.gripper = GripperModel(start_aperture_mm)
        self.time_s = 0.0
        self.engaged = False
        self.released = False
        self.missed = False
        self.miss_reason = ""
        self.dropped = False
        self.release_cause = ""
        self.crushed = False
        self.max_object_z = 0.0
        self._slip_m = 0.0
        self._slip_speed = 0.0
        self._fall_speed = 0.0
        self._fall_start_z = 0.0
        self._grip_offset_m = 0.0
        self._grip_yaw_offset = 0.0

    @property
    def jaw_yaw(self) -> float:
        """Heading of the jaw-closing axis on the table (rad)."""
        axis = self.tcp.rotation[:, JAW_AXIS]
        return float(np.arctan2(axis[1], axis[0]))

    @property
    def object_pose(self) -> np.ndarray:
        """True 4x4 pose of the object's base in the scene frame."""
        pose = table_pose(self.object_xy, self.object_yaw)
        pose[2, 3] = self.object_z
        return pose

    @property
    def target_pose(self) -> np.ndarray:
        return self.placement.target_pose()

    def reported_object_pose(self) -> np.ndarray:
        """The object pose as the tracker reports it this frame (bias + jitter, see the module docstring)."""
        c = self.conditions
        xy = self.object_xy + np.asarray(c.tracker_bias_m) + self.rng.normal(0.0, TRACKER_JITTER_SIGMA_M, 2)
        yaw = self.object_yaw + c.tracker_yaw_bias_rad + self.rng.normal(0.0, TRACKER_YAW_JITTER_SIGMA_RAD)
        pose = table_pose(xy, yaw)
        pose[2, 3] = self.object_z
        return pose

    def _object_force(self, aperture_mm: float) -> float:
        return self.obj.force_at(aperture_mm, self.conditions.stiffness_scale)

    def _update_engagement(self) -> None:
        if self.engaged or self.missed or self.dropped or self.released:
            return
        offset = self.object_xy - self.tcp.position[:2]
        height = self.tcp.position[2] - self.object_z
        if float(np.linalg.norm(offset)) < GRASP_ZONE_M and height < GRASP_HEIGHT_M + GRASP_ZONE_M:
            misalignment = wrap_half_turn(self.object_yaw - self.jaw_yaw)
            lateral_m = abs(float(offset @ [np.cos(self.jaw_yaw), np.sin(self.jaw_yaw)]))
            clearance_per_side_mm = 0.5 * (self.gripper.aperture_mm - self.obj.contact_width_mm)
            if abs(misalignment) > YAW_TOLERANCE_RAD:
                self.missed = True
                self.miss_reason = f"jaws turned {np.degrees(misalignment):.0f} deg from the object's grasp axis"
                return
            if clearance_per_side_mm < 1000.0 * lateral_m:
                self.missed = True
                self.miss_reason = (f"fingertip on the object: {1000 * lateral_m:.1f} mm off along the jaws, "
                                    f"{clearance_per_side_mm:.1f} mm clearance per side")
                return
            self.engaged = True
            self._grip_offset_m = height
            self._grip_yaw_offset = self.object_yaw - self.jaw_yaw
            self._slip_m = 0.0
            self._slip_speed = 0.0

    def _carry(self, dt: float, force: float) -> None:
        mass = self.obj.mass_kg
        load = mass * float(np.linalg.norm(self.tcp.acceleration + [0.0, 0.0, GRAVITY_M_S2]))
        static_capacity = 2.0 * self.conditions.mu * force
        kinetic_capacity = KINETIC_FRICTION_RATIO * static_capacity
        if self.object_z <= 1e-6 and mass * (GRAVITY_M_S2 + self.tcp.acceleration[2]) > static_capacity:
            # On the table and the grip cannot lift it: it stays put while the pads slide along it.
            if force <= 0.0:
                self._grip_offset_m = self.tcp.position[2]
                self._slip_m = 0.0
            else:
                self._slip_m = self.tcp.position[2] - self._grip_offset_m
            self._slip_speed = 0.0
            z = 0.0
        else:
            if self._slip_speed > 0.0 or load > static_capacity:
                self._slip_speed = max(0.0, self._slip_speed + (load - kinetic_capacity) / mass * dt)
            self._slip_m += self._slip_speed * dt
            z = self.tcp.position[2] - self._grip_offset_m - self._slip_m
            if z < 0.0:
                self._slip_m += z
                self._slip_speed = 0.0
                z = 0.0
        self.object_z = z
        if force > 0.0 or z > 0.0:
            self.object_xy = self.tcp.position[:2].copy()
            self.object_yaw = self.jaw_yaw + self._grip_yaw_offset
        if self._slip_m > PAD_LENGTH_M:
            self._release(SLIPPED)

    def _release(self, cause: str) -> None:
        """The jaws let go (module docstring): a lifted object is released for good, one that never left the
        table stays graspable."""
        self.engaged = False
        if self.object_z == 0.0 and self.max_object_z < DROP_HEIGHT_M:
            return
        self.released = True
        self.release_cause = cause
        self._fall_start_z = self.object_z
        self._fall_speed = 0.0

    def step(self, dt: float) -> None:
        self.time_s += dt
        self.tcp.step(dt)
        self._update_engagement()
        if self.engaged:
            force = self.gripper.step(dt, self._object_force)
            if force > self.obj.crush_force_n:
                self.crushed = True
            self._carry(dt, force)
            away = np.linalg.norm(self.tcp.position[:2] - self.object_xy) > GRASP_ZONE_M \
                or self.tcp.position[2] - self.object_z > GRASP_HEIGHT_M + PAD_LENGTH_M
            if self.engaged and force <= 0.0 and (self.object_z > 0.0 or away):
                self._release(LET_GO)
        else:
            self.gripper.step(dt, None)
            if self.object_z > 0.0:
                self._fall_speed += GRAVITY_M_S2 * dt
                self.object_z = max(0.0, self.object_z - self._fall_speed * dt)
                if self.object_z == 0.0 and self._fall_start_z > DROP_HEIGHT_M:
                    self.dropped = True
        self.max_object_z = max(self.max_object_z, self.object_z)

    def measured_grip_force(self) -> float:
        """The fingertip sensors' reading of the jaw normal force (N)."""
        return max(0.0, self.gripper.force_n + float(self.rng.normal(0.0, self.conditions.sensor_noise_n)))

    @property
    def placed_on_target(self) -> bool:
        return (self.released and self.object_z == 0.0 and not self.dropped and not self.missed
                and self.max_object_z >= LIFTED_HEIGHT_M
                and float(np.linalg.norm(self.object_xy - self.target_xy)) <= PLACE_TOLERANCE_M)
