"""The paper's grip-force controller (appendix E) as a pure state machine: no ROS, no clock of its own.

Phases
------
OPEN       the gripper follows the policy's aperture g (pre-shaping); the policy runs.
PRE_GRASP  entered on a close command: g < CLOSE_THRESHOLD = 0.05, or a force target f >= GRIP_REQUEST_FORCE_N
           (a policy learned from human demonstrations emits the hand's aperture, which on an object is the
           object's width, never "closed": its force channel is what says "hold"). The policy is PAUSED. The jaws close at
           `approach_speed_mm_s` until the fingertip force exceeds `contact_threshold_n`, then a PD loop
           regulates the force to `pregrasp_force_n` (5 N in the paper). Once the force stays within
           `settle_band_n` (0.75 N: one position count is ~1 N on a rigid object) for `settle_time_s` the
           policy is resumed.
TRACKING   PD on the force error tracks the policy's force f: aperture rate = -kp * (e - Td * dF/dt),
           e = f - F, the derivative taken on the (low-pass filtered) measured force so target steps do not
           kick. kp = bandwidth / k, with k the series stiffness of object and gripper servo, estimated as a
           secant from the contact point, so the same bandwidth holds on a rigid bottle and a chips bag.
RELEASE    g opens: the jaws open at full speed; back to OPEN when they are open.
FAULT      the force stream went stale (or NaN): the jaws open at full speed and the policy is paused until
           the force is fresh again and the jaws are open (or the policy commands open). It then re-arms in
           OPEN and resumes the policy; a policy still commanding close gets a new PRE_GRASP. Waiting for the
           policy to command open instead would deadlock: a paused policy never sends a new command.

Safety: the aperture rate is limited to `max_aperture_rate_mm_s`; the force target is clamped to
`max_force_n - force_margin_n`; a measured force above `max_force_n` opens at the maximum rate whatever the
PD says; the gripper's own force limit is set to max_force_n (the 2F-85 cannot go below 20 N);
anti-windup: the aperture command is not integrated further once it leads the jaws (after the servo's
deflection F / servo stiffness) by more than `max_lead_mm`.
"""
import enum
import math
from dataclasses import dataclass, fields, replace

from forceband_ur5.world.gripper import (FORCE_RANGE_N, SERVO_STIFFNESS_N_PER_MM, SPEED_RANGE_MM_S, STROKE_MM,
                                         GripperCommand)

CLOSE_THRESHOLD = 0.05
"""g is the normalised aperture (1 open, 0 closed). Below 0.05 (4 mm) the policy is asking to close: no
Table-2 object is narrower than that at first contact, so a pre-shaping aperture never reads as a close."""
GRIP_REQUEST_FORCE_N = 2.5
"""A force target at or above this is a close command too: below every Table-2 hold force (chips: 3.2 N), and
well above the contact threshold (0.8 N), which EMG2Force's error straddles. A learned f crosses it early only
if its labels carry force away from a touch: forceband_retarget's contact gate zeroes those."""
RELEASE_REQUEST_FORCE_N = 1.25
"""Once closed, the force target must fall below this (with g open) to release: hysteresis, so a learned
force near the threshold does not open and close the jaws."""


class Phase(enum.IntEnum):
    OPEN = 0
    PRE_GRASP = 1
    TRACKING = 2
    RELEASE = 3
    FAULT = 4


@dataclass(frozen=True)
class ControllerConfig:
    pregrasp_force_n: float = 5.0
    contact_threshold_n: float = 0.5
    approach_speed_mm_s: float = 20.0
    settle_band_n: float = 0.75
    settle_time_s: float = 0.15
    pregrasp_max_rate_mm_s: float = 15.0
    bandwidth_rad_s: float = 5.0
    derivative_time_s: float = 0.02
    force_filter_time_s: float = 0.01
    max_aperture_rate_mm_s: float = 40.0
    max_force_n: float = 25.0
    force_margin_n: float = 2.0
    stale_after_s: float = 0.1
    max_lead_mm: float = 3.0
    initial_stiffness_n_per_mm: float = 1.0
    min_stiffness_n_per_mm: float = 0.05
    servo_stiffness_n_per_mm: float = SERVO_STIFFNESS_N_PER_MM

    def __post_init__(self):
        for item in fields(self):
            value = getattr(self, item.name)
            if not math.isfinite(value) or value <= 0.0:
                raise ValueError(f"controller parameter {item.name} must be a positive number, got {value}")
        if self.max_force_n - self.force_margin_n <= self.pregrasp_force_n:
            raise ValueError(f"max_force_n ({self.max_force_n}) - force_margin_n ({self.force_margin_n}) must "
                             f"exceed pregrasp_force_n ({self.pregrasp_force_n})")
        if self.contact_threshold_n >= self.pregrasp_force_n:
            raise ValueError("contact_threshold_n must be below pregrasp_force_n")
        if not SPEED_RANGE_MM_S[0] <= self.approach_speed_mm_s <= SPEED_RANGE_MM_S[1]:
            raise ValueError(f"approach_speed_mm_s must be within the 2F-85's {SPEED_RANGE_MM_S} mm/s")

    @classmethod
    def from_mapping(cls, values: dict) -> "ControllerConfig":
        known = {item.name for item in fields(cls)}
        unknown = sorted(set(values) - known)
        if unknown:
            raise ValueError(f"unknown controller parameters {unknown}; known: {sorted(known)}")
        return cls(**{key: float(value) for key, value in values.items()})


@dataclass(frozen=True)
class ControllerInput:
    time_s: float
    aperture_command: float
    """The policy's g: normalised aperture, 1 open .. 0 closed."""
    target_force_n: float
    measured_force_n: float
    force_stamp_s: float
    """When the force sample was measured (same clock as time_s)."""
    aperture_mm: float
    """Measured jaw aperture."""


@dataclass(frozen=True)
class ControllerOutput:
    phase: Phase
    command: GripperCommand
    policy_paused: bool
    target_force_n: float
    """The force actually tracked (after clamping; the pre-grasp force during PRE_GRASP)."""
    stiffness_n_per_mm: float
    message: str = ""


class ForceController:
    def __init__(self, config: ControllerConfig = ControllerConfig()):
        self.config = config
        self.phase = Phase.OPEN
        self._aperture_cmd = STROKE_MM
        self._contact_aperture = None
        self._filtered_force = 0.0
        self._force_rate = 0.0
        self._last_time = None
        self._settled_since = None
        self._stiffness = config.initial_stiffness_n_per_mm
        self._message = ""
        self._policy_aperture = 1.0
        self._policy_closing = False

    @property
    def _force_limit_n(self) -> float:
        return min(max(self.config.max_force_n, FORCE_RANGE_N[0]), FORCE_RANGE_N[1])

    def _command(self, aperture_mm: float, speed_mm_s: float) -> GripperCommand:
        return GripperCommand(aperture_mm, speed_mm_s, self._force_limit_n).clipped()

    def _update_stiffness(self, force: float, aperture_mm: float) -> None:
        """Secant stiffness of object + servo in series, from the contact point."""
        if self._contact_aperture is None or force < 3.0 * self.config.contact_threshold_n:
            return
        compression = self._contact_aperture - aperture_mm
        object_stiffness = force / max(compression, 0.1)
        series = 1.0 / (1.0 / object_stiffness + 1.0 / self.config.servo_stiffness_n_per_mm)
        self._stiffness = max(series, self.config.min_stiffness_n_per_mm)

    def _pd_step(self, target: float, force: float, aperture_mm: float, dt: float, max_rate: float) -> None:
        cfg = self.config
        gain = cfg.bandwidth_rad_s / self._stiffness
        rate = -gain * ((target - force) - cfg.derivative_time_s * self._force_rate)
        rate = min(max(rate, -max_rate), max_rate)
        if force >= cfg.max_force_n:
            rate = cfg.max_aperture_rate_mm_s
        proposed = self._aperture_cmd + rate * dt
        servo_position = aperture_mm - force / cfg.servo_stiffness_n_per_mm
        leads = (proposed - servo_position) * math.copysign(1.0, rate) > cfg.max_lead_mm
        if not leads or rate > 0.0 and force >= cfg.max_force_n:
            self._aperture_cmd = min(max(proposed, 0.0), STROKE_MM)

    def _close_requested(self, aperture_command: float, target_force_n: float) -> bool:
        holding = self.phase in (Phase.PRE_GRASP, Phase.TRACKING)
        grip = RELEASE_REQUEST_FORCE_N if holding else GRIP_REQUEST_FORCE_N
        return aperture_command < CLOSE_THRESHOLD or (math.isfinite(target_force_n) and target_force_n >= grip)

    def update(self, inp: ControllerInput) -> ControllerOutput:
        """One control step. A non-finite g (a diverged policy) holds the last finite one and the close
        decision made with it (open before any), so it neither drops a held object nor starts a grasp."""
        cfg = self.config
        if math.isfinite(inp.aperture_command):
            self._policy_aperture = inp.aperture_command
            self._policy_closing = self._close_requested(inp.aperture_command, inp.target_force_n)
        else:
            inp = replace(inp, aperture_command=self._policy_aperture)
        dt = 0.0 if self._last_time is None else max(inp.time_s - self._last_time, 0.0)
        self._last_time = inp.time_s
        closing = self._policy_closing
        fresh = math.isfinite(inp.measured_force_n) and inp.time_s - inp.force_stamp_s <= cfg.stale_after_s
        force = inp.measured_force_n if fresh else 0.0
        if dt > 0.0 and fresh:
            alpha = dt / (cfg.force_filter_time_s + dt)
            previous = self._filtered_force
            self._filtered_force += alpha * (force - self._filtered_force)
            self._force_rate = (self._filtered_force - previous) / dt

        if not fresh and self.phase != Phase.FAULT:
            self.phase = Phase.FAULT
            self._message = ("fingertip force missing or not finite: opening the gripper"
                             if not math.isfinite(inp.measured_force_n) else
                             f"fingertip force stale for {inp.time_s - inp.force_stamp_s:.3f} s "
                             f"(limit {cfg.stale_after_s} s): opening the gripper")
        if self.phase == Phase.FAULT:
            if fresh and (not closing or inp.aperture_mm >= STROKE_MM - 1.0):
                self.phase = Phase.OPEN
                self._message = "force data fresh again: controller re-armed"
            else:
                self._aperture_cmd = STROKE_MM
                return self._output(inp, self._command(STROKE_MM, SPEED_RANGE_MM_S[1]), True, 0.0)

        if self.phase in (Phase.PRE_GRASP, Phase.TRACKING) and not closing:
            self.phase = Phase.RELEASE
        if self.phase == Phase.RELEASE:
            if inp.aperture_mm >= inp.aperture_command * STROKE_MM - 1.0 or closing:
                self.phase = Phase.OPEN
            else:
                self._aperture_cmd = inp.aperture_command * STROKE_MM
                return self._output(inp, self._command(self._aperture_cmd, SPEED_RANGE_MM_S[1]), False, 0.0)

        if self.phase == Phase.OPEN:
            if not closing:
                self._aperture_cmd = inp.aperture_command * STROKE_MM
                return self._output(inp, self._command(self._aperture_cmd, SPEED_RANGE_MM_S[1]), False, 0.0)
            self.phase = Phase.PRE_GRASP
            self._aperture_cmd = inp.aperture_mm
            self._contact_aperture = None
            self._settled_since = None
            self._stiffness = cfg.initial_stiffness_n_per_mm
            self._message = "close command: policy paused for the pre-grasp"

        if self.phase == Phase.PRE_GRASP:
            if self._contact_aperture is None:
                if force > cfg.contact_threshold_n:
                    self._contact_aperture = inp.aperture_mm
                    self._aperture_cmd = inp.aperture_mm
                elif inp.aperture_mm <= 1.0:
                    self.phase = Phase.TRACKING
                    self._message = "closed without touching anything: policy resumed"
                else:
                    self._aperture_cmd = max(self._aperture_cmd - cfg.approach_speed_mm_s * dt, 0.0)
                    return self._output(inp, self._command(self._aperture_cmd, cfg.approach_speed_mm_s),
                                        True, cfg.pregrasp_force_n)
            if self.phase == Phase.PRE_GRASP:
                self._update_stiffness(force, inp.aperture_mm)
                self._pd_step(cfg.pregrasp_force_n, force, inp.aperture_mm, dt, cfg.pregrasp_max_rate_mm_s)
                if abs(force - cfg.pregrasp_force_n) <= cfg.settle_band_n:
                    self._settled_since = inp.time_s if self._settled_since is None else self._settled_since
                else:
                    self._settled_since = None
                if self._settled_since is not None and inp.time_s - self._settled_since >= cfg.settle_time_s:
                    self.phase = Phase.TRACKING
                    self._message = f"pre-grasp settled at {force:.2f} N: policy resumed"
                return self._output(inp, self._command(self._aperture_cmd, SPEED_RANGE_MM_S[1]),
                                    self.phase == Phase.PRE_GRASP, cfg.pregrasp_force_n)

        target = min(max(inp.target_force_n, 0.0), cfg.max_force_n - cfg.force_margin_n) \
            if math.isfinite(inp.target_force_n) else cfg.pregrasp_force_n
        self._update_stiffness(force, inp.aperture_mm)
        self._pd_step(target, force, inp.aperture_mm, dt, cfg.max_aperture_rate_mm_s)
        return self._output(inp, self._command(self._aperture_cmd, SPEED_RANGE_MM_S[1]), False, target)

    def _output(self, inp, command, paused, target) -> ControllerOutput:
        return ControllerOutput(self.phase, command, paused, target, self._stiffness, self._message)
