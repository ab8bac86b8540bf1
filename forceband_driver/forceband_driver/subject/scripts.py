"""Scripted activity: one episode (reach, grasp, manipulate, release, return) as per-sample trajectories.

An episode is written as keyframes - wrist pose, hand aperture and grip-force levels at chosen times - joined
by minimum-jerk segments (the smooth bell-shaped velocity profile of human reaching, Flash & Hogan), then
sampled at SAMPLE_RATE_HZ. Grip forces follow the grip-load coupling of human grasping: the thumb balances the
opposing fingers, the hold level scales with object weight (slip limit times a safety margin) and with the
inertial load while the object is moved, and soft objects are squeezed harder.

The physiology lives in constants.py; the timing and level ranges written inline in each action function
below are the choreography of that action (how long a reach or a twist takes, how far an object is lifted).
"""
from dataclasses import dataclass

import numpy as np
from scipy import signal

from forceband_driver.schema import FINGERS, SAMPLE_RATE_HZ
from forceband_driver.subject import constants as k

POSE_FIELDS = ("x", "y", "z", "roll", "pitch", "yaw", "aperture")
"""The keyframed pose: wrist position (m, world), forearm roll/pitch/yaw (rad), hand aperture (m)."""



@dataclass
class Episode:
    """One scripted episode sampled at SAMPLE_RATE_HZ; every array has the episode's n samples."""

    action: str
    gesture: str
    object_name: str
    object_weight_kg: float
    force_n: np.ndarray  # (n, 5) per-finger force, FINGERS order
    position_m: np.ndarray  # (n, 3) wrist position, world frame
    acceleration_mps2: np.ndarray  # (n, 3) wrist acceleration, world frame (analytic, gravity excluded)
    euler_rad: np.ndarray  # (n, 3) roll, pitch, yaw of the forearm
    roll_acceleration_rads2: np.ndarray  # (n,)
    aperture_m: np.ndarray  # (n,) thumb-index opening
    aperture_speed_mps: np.ndarray  # (n,)
    held: np.ndarray  # (n,) bool, object in the hand
    object_position_m: np.ndarray  # (n, 3)


def min_jerk(times, values, t):
    """Piecewise minimum-jerk interpolation of keyframes; returns value, velocity, acceleration at times t.

    times (K,) strictly increasing, values (K, D). Before the first and after the last key the value holds."""
    times = np.asarray(times, dtype=float)
    values = np.asarray(values, dtype=float).reshape(len(times), -1)
    segment = np.clip(np.searchsorted(times, t, side="right") - 1, 0, len(times) - 2)
    start = times[segment]
    span = times[segment + 1] - start
    s = np.clip((t - start) / span, 0.0, 1.0)[:, None]
    delta = values[segment + 1] - values[segment]
    span = span[:, None]
    value = values[segment] + delta * (10 * s**3 - 15 * s**4 + 6 * s**5)
    velocity = delta * (30 * s**2 - 60 * s**3 + 30 * s**4) / span
    acceleration = delta * (60 * s - 180 * s**2 + 120 * s**3) / span**2
    return value, velocity, acceleration


@dataclass
class _Grip:
    """One contact event: which fingers share the force and the thumb's force keyframes."""

    share: np.ndarray  # (5,) thumb = 1 when it opposes; a lone finger press has only that finger
    times: list
    levels: list
    carries_load: bool  # the object is lifted: grip follows the inertial load (g + vertical acceleration)


class _Builder:
    """Writes keyframes of one episode; times advance as moves are appended."""

    def __init__(self, rng, user, action, gesture, object_name, object_xy):
        self.rng = rng
        self.user = user
        self.action = action
        self.gesture = gesture
        self.object_name = object_name
        self.weight = k.OBJECTS[object_name]
        self.width = k.OBJECT_WIDTH_M[object_name]
        self.stiffness = k.OBJECT_STIFFNESS[object_name]
        home = dict(zip(POSE_FIELDS, (*k.HOME_POSITION_M, 0.0, 0.0, 0.0, k.REST_APERTURE_M)))
        self.key_times = [0.0]
        self.key_poses = [home]
        self.grips = []
        self.held_intervals = []
        self.wild = gesture == "in_the_wild"
        self.object_xy = object_xy

    def object_spot(self, x_range, y_range):
        """Where the object stands: where the last episode left it, else a random spot on the table."""
        if self.object_xy is not None:
            return float(self.object_xy[0]), float(self.object_xy[1])
        return float(self.rng.uniform(*x_range)), float(self.rng.uniform(*y_range))

    @property
    def now(self):
        return self.key_times[-1]

    @property
    def pose(self):
        return self.key_poses[-1]

    def duration(self, low, high):
        """A movement time for this user: tempo-scaled, and more irregular in free-form interaction."""
        if self.wild:
            low, high = 0.7 * low, 1.5 * high
        return float(self.rng.uniform(low, high) * self.user.tempo)

    def move(self, seconds, **changes):
        pose = dict(self.pose)
        pose.update(changes)
        self.key_times.append(self.now + max(seconds, 1e-3))
        self.key_poses.append(pose)

    def wait(self, seconds):
        self.move(seconds)

    def finger_share(self):
        """Opposing-finger shares for this gesture; free-form grasps pick fingers at random each time."""
        if not self.wild:
            share = k.FINGER_SHARE[self.gesture].copy()
        else:
            used = self.rng.random(5) < k.WILD_FINGER_PROBABILITY
            used[0] = True
            if not used[1:].any():
                used[1] = True
            share = np.zeros(5)
            share[1:][used[1:]] = self.rng.dirichlet(np.full(used[1:].sum(), 2.0))
        share[0] = 1.0
        return share

    def hold_level(self, lifted):
        """Thumb force to hold this object: slip limit x margin when lifted, plus a deformation squeeze."""
        slip = k.GRIP_SAFETY_MARGIN * self.weight * k.GRAVITY_MPS2 / (2 * k.FRICTION_COEFFICIENT) if lifted else 0.0
        squeeze = self.rng.uniform(1.0, 2.8) + (1 - self.stiffness) * self.rng.uniform(0.5, 3.0)
        return self.capped(self.user.grip_style * (slip + squeeze))

    def capped(self, thumb_force):
        """Keeps a thumb force level within comfortable manipulation forces (and above the touch level)."""
        return float(np.clip(thumb_force, 0.5, k.MAX_VOLUNTARY_SHARE * self.user.finger_mvc_n[0]))

    def grasp_target(self, x, y, z):
        """Wrist position and heading that put the grasp point on (x, y, z)."""
        yaw = float(np.arctan2(y, x) * 0.6)
        return dict(x=x - k.HAND_LENGTH_M * np.cos(yaw), y=y - k.HAND_LENGTH_M * np.sin(yaw), z=z, yaw=yaw)

    def reach(self, target, roll):
        """Transport the hand while pre-shaping the aperture beyond the object width (peak at ~60 %)."""
        seconds = self.duration(0.7, 1.2)
        start = self.pose
        via = {f: start[f] + 0.75 * (target[f] - start[f]) for f in target}
        self.move(0.6 * seconds, **via, roll=start["roll"] + 0.7 * (roll - start["roll"]),
                  aperture=self.width + self.rng.uniform(0.025, 0.05))
        self.move(0.4 * seconds, **target, roll=roll)
        self.move(self.duration(0.15, 0.3), aperture=self.width)

    def retract(self):
        self.move(self.duration(0.15, 0.3), aperture=self.width + self.rng.uniform(0.015, 0.03))
        self.move(self.duration(0.7, 1.2), x=k.HOME_POSITION_M[0], y=k.HOME_POSITION_M[1],
                  z=k.HOME_POSITION_M[2], roll=0.0, pitch=0.0, yaw=0.0, aperture=k.REST_APERTURE_M)

    def grip(self, level_keys, share=None, carries_load=False):
        """Adds a contact event from (seconds from now, level) keys; the last level should be 0."""
        times = [self.now + dt for dt, _ in level_keys]
        levels = [lv for _, lv in level_keys]
        self.grips.append(_Grip(self.finger_share() if share is None else share, times, levels, carries_load))

    def squeezes(self, level, hold_s, max_squeezes):
        """Hold keys with a few squeezes (smooth bumps above the hold level), relative to the hold start."""
        keys = []
        t = 0.0
        for _ in range(int(self.rng.integers(0, max_squeezes + 1))):
            gap = self.rng.uniform(0.2, 0.8)
            rise, top, fall = self.rng.uniform(0.2, 0.45), self.rng.uniform(0.1, 0.6), self.rng.uniform(0.2, 0.5)
            peak = max(self.capped(level * self.rng.uniform(1.4, 2.6)), level)
            keys += [(t + gap, level), (t + gap + rise, peak), (t + gap + rise + top, peak),
                     (t + gap + rise + top + fall, level)]
            t += gap + rise + top + fall
        keys.append((max(t + 0.2, hold_s), level))
        return keys

    def free_contacts(self):
        """Free-form extras: single-finger presses and taps with the hand wandering between them."""
        for _ in range(int(self.rng.integers(1, 4))):
            spot = self.grasp_target(self.rng.uniform(0.33, 0.52), self.rng.uniform(-0.2, 0.2),
                                     self.rng.uniform(0.03, 0.1))
            self.move(self.duration(0.5, 1.0), **spot, roll=self.rng.uniform(-0.4, 0.6),
                      pitch=self.rng.uniform(-0.25, 0.15), aperture=self.rng.uniform(0.02, 0.08))
            finger = self.rng.choice(5, p=k.WILD_PRESS_FINGER_WEIGHTS)
            share = np.zeros(5)
            if finger > 0:  # the thumb is independent; the four fingers drag their neighbours along
                share[max(finger - 1, 1):finger + 2] = k.ENSLAVING * self.rng.uniform(0.5, 1.5)
            share[finger] = 1.0
            if self.rng.random() < 0.5:  # tap
                level, rise, top = self.rng.uniform(1.0, 5.0), self.rng.uniform(0.06, 0.12), self.rng.uniform(0.05, 0.2)
            else:  # press
                level, rise, top = self.rng.uniform(1.5, 8.0), self.rng.uniform(0.15, 0.3), self.rng.uniform(0.4, 2.0)
            level *= self.user.grip_style
            self.grip([(0.0, 0.0), (rise, level), (rise + top, level * self.rng.uniform(0.7, 1.3)),
                       (2 * rise + top, 0.0)], share=share)
            self.wait(2 * rise + top + self.rng.uniform(0.1, 0.4))


def _pinch_grasp(b):
    obj = b.grasp_target(*b.object_spot((0.38, 0.5), (-0.15, 0.15)), b.rng.uniform(0.03, 0.07))
    b.reach(obj, roll=b.rng.normal(0.15, 0.15))
    lifted = b.rng.random() < 0.4
    level = b.hold_level(lifted)
    ramp = b.duration(0.15, 0.35)
    hold_keys = b.squeezes(level, b.duration(2.0, 5.0), 3)
    hold_s = hold_keys[-1][0]
    release = b.duration(0.1, 0.3)
    b.grip([(0.0, 0.0), (ramp, level)] + [(ramp + t, lv) for t, lv in hold_keys] + [(ramp + hold_s + release, 0.0)],
           carries_load=lifted)
    start = b.now
    b.wait(ramp)
    if lifted:
        dz = b.rng.uniform(0.03, 0.08)
        b.move(0.3 * hold_s, z=b.pose["z"] + dz)
        b.wait(0.4 * hold_s)
        b.move(0.3 * hold_s, z=b.pose["z"] - dz)
    else:
        b.wait(hold_s)
    b.held_intervals.append((start, b.now))
    b.wait(release)
    b.retract()


def _pick_and_place(b):
    obj = b.grasp_target(*b.object_spot((0.38, 0.5), (-0.15, 0.15)), b.rng.uniform(0.04, 0.08))
    b.reach(obj, roll=b.rng.uniform(0.0, 1.3))
    level = b.hold_level(lifted=True)
    ramp, preload = b.duration(0.15, 0.3), b.duration(0.1, 0.3)
    lift, transport, lower = b.duration(0.5, 0.8), b.duration(0.8, 1.5), b.duration(0.5, 0.8)
    settle, release = b.duration(0.1, 0.3), b.duration(0.15, 0.3)
    carry = lift + transport + lower
    keys = [(0.0, 0.0), (ramp, 0.6 * level), (ramp + preload, level)]
    if b.rng.random() < 0.3:  # a squeeze while carrying (checking the grip)
        keys += [(ramp + preload + 0.4 * carry, b.capped(level * b.rng.uniform(1.3, 1.8))),
                 (ramp + preload + 0.7 * carry, level)]
    keys += [(ramp + preload + carry, level), (ramp + preload + carry + settle, 0.7 * level),
             (ramp + preload + carry + settle + release, 0.0)]
    b.grip(keys, carries_load=True)
    start = b.now
    b.wait(ramp + preload)
    dz = b.rng.uniform(0.08, 0.18)
    b.move(lift, z=b.pose["z"] + dz)
    place_y = np.clip(b.pose["y"] + b.rng.choice([-1, 1]) * b.rng.uniform(0.1, 0.3), -0.25, 0.25)
    place = b.grasp_target(b.rng.uniform(0.35, 0.5), place_y, 0.0)
    b.move(transport, x=place["x"], y=place["y"], yaw=place["yaw"], roll=b.pose["roll"] + b.rng.normal(0, 0.2))
    b.move(lower, z=b.pose["z"] - dz)
    b.held_intervals.append((start, b.now + settle))
    b.wait(settle + release)
    b.retract()


def _open_close(b):
    obj = b.grasp_target(*b.object_spot((0.38, 0.48), (-0.1, 0.12)), b.rng.uniform(0.1, 0.16))
    b.reach(obj, roll=b.rng.uniform(-0.2, 0.2))
    direction = b.rng.choice([-1.0, 1.0])
    for _ in range(int(b.rng.integers(2, 5))):
        level = b.capped(b.user.grip_style * b.rng.uniform(4.0, 12.0))
        ramp, twist, release = b.duration(0.12, 0.25), b.duration(0.45, 0.8), b.duration(0.1, 0.2)
        b.grip([(0.0, 0.0), (ramp, level), (ramp + 0.5 * twist, b.capped(level * b.rng.uniform(1.0, 1.4))),
                (ramp + twist, level), (ramp + twist + release, 0.0)])
        start = b.now
        b.wait(ramp)
        b.move(twist, roll=b.pose["roll"] + direction * b.rng.uniform(0.6, 1.1))
        b.held_intervals.append((start, b.now))
        b.wait(release)
        b.move(b.duration(0.1, 0.15), aperture=b.width + 0.015)
        b.move(b.duration(0.3, 0.5), roll=b.pose["roll"] - direction * b.rng.uniform(0.6, 1.1))
        b.move(b.duration(0.1, 0.15), aperture=b.width)
    b.retract()


def _pour(b):
    obj = b.grasp_target(*b.object_spot((0.38, 0.48), (-0.15, 0.1)), b.rng.uniform(0.06, 0.1))
    b.reach(obj, roll=b.rng.uniform(1.2, 1.5))
    level = b.hold_level(lifted=True)
    ramp, lift, move = b.duration(0.15, 0.3), b.duration(0.5, 0.8), b.duration(0.6, 1.0)
    tilt, pour, untilt = b.duration(1.0, 1.6), b.duration(1.0, 3.0), b.duration(0.8, 1.2)
    back, release = b.duration(0.6, 1.0), b.duration(0.15, 0.3)
    tilt_factor = b.capped(level * b.rng.uniform(1.2, 1.5)) / level  # the tilted load twists the grasp: grip more
    t_tilted = ramp + lift + move + tilt
    b.grip([(0.0, 0.0), (ramp, level), (ramp + lift + move, level), (t_tilted, level * tilt_factor),
            (t_tilted + pour, level * tilt_factor * 0.9), (t_tilted + pour + untilt, level * 0.9),
            (t_tilted + pour + untilt + 2 * back, level * 0.9), (t_tilted + pour + untilt + 2 * back + release, 0.0)],
           carries_load=True)
    start = b.now
    home_z, home_xy = b.pose["z"], (b.pose["x"], b.pose["y"], b.pose["yaw"])
    b.wait(ramp)
    b.move(lift, z=home_z + b.rng.uniform(0.1, 0.15))
    cup = b.grasp_target(b.rng.uniform(0.4, 0.5), b.pose["y"] + b.rng.uniform(0.12, 0.22), 0.0)
    b.move(move, x=cup["x"], y=cup["y"], yaw=cup["yaw"])
    b.move(tilt, roll=b.pose["roll"] - b.rng.uniform(1.3, 1.9), pitch=b.rng.uniform(-0.15, 0.05))
    b.wait(pour)
    b.move(untilt, roll=b.rng.uniform(1.2, 1.5), pitch=0.0)
    b.move(back, x=home_xy[0], y=home_xy[1], yaw=home_xy[2])
    b.move(back, z=home_z)
    b.held_intervals.append((start, b.now))
    b.wait(release)
    b.retract()


_ACTION_SCRIPTS = {"pinch_grasp": _pinch_grasp, "pick_and_place": _pick_and_place, "open_close": _open_close,
                   "pour": _pour}


def script_episode(rng, user, action, gesture, object_name, lead_in_s=0.3, object_xy=None) -> Episode:
    """Scripts and samples one episode; it starts and ends at rest in the home pose with no contact.

    object_xy: where the object stands on the table (where the previous episode put it), None for anywhere."""
    b = _Builder(rng, user, action, gesture, object_name, object_xy)
    b.wait(lead_in_s)
    if b.wild and rng.random() < 0.5:
        b.free_contacts()
    _ACTION_SCRIPTS[action](b)
    if b.wild and rng.random() < 0.5:
        b.free_contacts()
        b.retract()
    b.wait(0.3)
    return _sample(b)


def _sample(b) -> Episode:
    fs = SAMPLE_RATE_HZ
    n = int(np.ceil(b.now * fs))
    t = np.arange(n) / fs
    poses = np.array([[p[f] for f in POSE_FIELDS] for p in b.key_poses])
    value, velocity, acceleration = min_jerk(b.key_times, poses, t)
    position, euler, aperture = value[:, 0:3], value[:, 3:6], np.maximum(value[:, 6], 0.0)
    held = np.zeros(n, dtype=bool)
    for start, end in b.held_intervals:
        held |= (t >= start) & (t < end)

    force = np.zeros((n, len(FINGERS)))
    load = 1.0 + acceleration[:, 2] / k.GRAVITY_MPS2
    for g in b.grips:
        level, _, _ = min_jerk(g.times, np.array(g.levels), t)
        level = level[:, 0] * (load if g.carries_load else 1.0)
        active = (t >= g.times[0]) & (t <= g.times[-1])
        for finger in np.flatnonzero(g.share):
            delay = 0.0 if finger == 0 else b.rng.uniform(0.0, 0.06) + 0.02 * (finger >= 3)
            shifted = np.interp(t - delay, t, level * active, left=0.0, right=0.0)
            force[:, finger] += g.share[finger] * shifted
    wobble = _fluctuation(b.rng, n, _FORCE_WOBBLE_SOS, k.FORCE_WOBBLE)
    force *= 1.0 + wobble + _fluctuation(b.rng, n, _FORCE_TREMOR_SOS, k.FORCE_TREMOR)
    force = np.maximum(force, 0.0)

    # The object sits where the grasp point was while held; before the first grasp where it is picked up,
    # after a release where it was put down.
    grasp_point = position + k.HAND_LENGTH_M * np.stack([np.cos(euler[:, 2]), np.sin(euler[:, 2]), np.zeros(n)], 1)
    last_held = np.maximum.accumulate(np.where(held, np.arange(n), -1))
    first_held = np.flatnonzero(held)[0] if held.any() else n - 1
    object_position = grasp_point[np.where(last_held >= 0, last_held, first_held)]

    return Episode(
        action=b.action, gesture=b.gesture, object_name=b.object_name, object_weight_kg=b.weight,
        force_n=force, position_m=position, acceleration_mps2=acceleration[:, 0:3], euler_rad=euler,
        roll_acceleration_rads2=acceleration[:, 3], aperture_m=aperture, aperture_speed_mps=velocity[:, 6],
        held=held, object_position_m=object_position,
    )


_FORCE_WOBBLE_SOS = signal.butter(2, 1.5, "lowpass", fs=SAMPLE_RATE_HZ, output="sos")
_FORCE_TREMOR_SOS = signal.butter(2, (8.0, 12.0), "bandpass", fs=SAMPLE_RATE_HZ, output="sos")


def _fluctuation(rng, n, sos, rms):
    """Zero-phase band-limited noise per finger with the given RMS (force wobble, tremor), length n."""
    raw = rng.standard_normal((n + 500, 5))
    filtered = signal.sosfiltfilt(sos, raw, axis=0)[250:250 + n]
    return rms * filtered / (filtered.std(axis=0, keepdims=True) + 1e-12)
