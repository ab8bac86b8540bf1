"""A synthetic human demonstration of pick -> squeeze -> place of one Table-2 object, with what a camera and a
hand tracker would make of it.

The choreography follows forceband_ur5/plans.py (so a policy trained on it is executable by the simulated UR5
at its TCP speeds, and the force controller's pre-grasp pause fits in the closing phase): reach from a start
pose above the table to a top-down pinch at task.GRASP_HEIGHT_M with the hand yawed to the object's grasp axis,
pre-shaping the aperture to the object's width + PRESHAPE_CLEARANCE_M; close; ramp the grip to the object's
hold force; lift; squeeze (hold -> squeeze_force_n peak -> hold; the chips only hold); transport to the target;
lower; open; retreat. Phase durations are plans.py's, scaled per demonstration by a random tempo. The grip
force f (thumb = index = f, so mean(thumb, index) = f) is the table's hold and squeeze levels scaled per
demonstration by N(1, FORCE_VARIABILITY) (human repetition variability), with a slow wobble and tremor; the
pad gap while holding is where the object pushes back with f (GraspObject.aperture_at), the curve the robot
world uses.

The same IMU, muscle and sEMG models as every other subject recording turn the motion and forces into the
band's signals at 250 Hz (session._Engine). The hand (subject/hand.py), the object and the target are sampled
at the camera's 30 fps; `observe` renders each frame (scene_render) and adds tracker noise: keypoint jitter
(white plus a slow common drift), confidences, landmarks hidden behind the object or the hand (the thumb tip
behind the object in a top-down pinch: lower confidence, more jitter, sometimes dropped), whole-hand dropouts,
and object pose noise (a per-demonstration bias plus jitter, mm and degrees). The truth is kept alongside.
"""
import itertools
from dataclasses import dataclass

import numpy as np
from scipy import signal
from scipy.spatial.transform import Rotation

from forceband_driver.objects import OBJECTS as TABLE2_OBJECTS
from forceband_driver.schema import CAMERA_FPS, FINGERS, GRIP_FINGERS, HAND_LANDMARKS, SAMPLE_RATE_HZ, grip_force
from forceband_driver.subject import constants as k
from forceband_driver.subject.hand import PinchHand
from forceband_driver.subject.scripts import Episode, _fluctuation, _FORCE_TREMOR_SOS, _FORCE_WOBBLE_SOS, min_jerk
from forceband_driver.subject.session import _PER_SAMPLE, EpisodeStream, _Engine, stream_signals
from forceband_driver.task import (GRASP_HEIGHT_M, START_HEIGHT_RANGE_M, START_OFFSET_M, START_XY_M, Placement,
                                   draw_placement)

ACTION, GESTURE = "pick_and_place", "2_finger"
"""The subject's action and gesture categories a demonstration belongs to (session metadata)."""

# --- choreography (plan time of forceband_ur5/plans.py, seconds) ---------------------------------------------
CLOSE_AT_S = 1.2
CLOSE_DURATION_S = 0.15
HOLD_RAMP_END_S = 1.7
LIFT_START_S, LIFT_END_S = 1.7, 2.7
SQUEEZE_START_S, SQUEEZE_RAMP_S, SQUEEZE_DWELL_S = 2.9, 0.6, 0.6
SQUEEZE_END_S = 4.9
TRANSPORT_END_S = 6.4
LOWER_END_S = 7.2
OPEN_AT_S, OPEN_DURATION_S = 7.3, 0.2
RELEASE_OPENING_S = 0.25
"""The grip force falls to zero over OPEN_DURATION_S, then the fingers open to the pre-shape."""
RETREAT_START_S, END_S = 7.9, 8.7
LIFT_M = 0.12
PLACE_CLEARANCE_M = 0.004
PRESHAPE_CLEARANCE_M = 0.015
LEAD_IN_S, TAIL_S = (0.4, 0.8), (0.3, 0.6)
TEMPO_RANGE = (0.9, 1.15)
"""Per-demonstration time scale of all phases (people repeat a task at slightly different speeds)."""

# --- human variability --------------------------------------------------------------------------------------
FORCE_VARIABILITY = 0.08
"""Relative std of the demonstrated hold and squeeze levels between repetitions (plans.FORCE_PROFILE_SIGMA)."""
FORCE_WOBBLE, FORCE_TREMOR = 0.03, 0.01
"""Relative RMS of the slow wobble and the tremor of the grip force within one demonstration."""
GRASP_OFFSET_SIGMA_M = 0.003
GRASP_YAW_SIGMA_RAD = np.radians(3.0)
"""Where on the object the pinch lands (along the object's y) and how well the hand is turned to it."""

# --- arm ----------------------------------------------------------------------------------------------------
FOREARM_LENGTH_M = 0.26
SHOULDER_XY_M = (-0.02, -0.2)
WRIST_DEVIATION_RAD = 0.45
"""The forearm points from the right shoulder towards the hand, within this much of the hand's heading."""
FOREARM_PITCH_RAD = 0.25
FOREARM_ROLL_SIGMA_RAD = 0.08

# --- tracker noise ------------------------------------------------------------------------------------------
KEYPOINT_JITTER_M = 0.002
KEYPOINT_DRIFT_M = 0.0015
"""White per-landmark jitter and the slow (< 1 Hz) drift of the whole hand estimate (depth error)."""
OCCLUSION_MARGIN_M = 0.01
"""A landmark is hidden by the object when the object's surface at its pixel is this much closer to the camera.
(A tracker infers landmarks hidden by the hand itself from the hand's shape; the object hides them.)"""
OCCLUDED_CONFIDENCE = (0.15, 0.6)
OCCLUDED_JITTER_FACTOR = 1.5
OCCLUDED_DROP_PROBABILITY = 0.2
"""Hidden landmarks: lower confidence, wilder guesses, and sometimes no guess at all (NaN, confidence 0)."""
HAND_DROPOUT_RATE_PER_FRAME = 0.008
HAND_DROPOUT_FRAMES = (1, 10)
"""Whole-hand losses (motion blur, the tracker re-detecting): start rate per frame, length range."""
OBJECT_BIAS_M, OBJECT_JITTER_M = 0.002, 0.0015
OBJECT_YAW_BIAS_RAD, OBJECT_ANGLE_JITTER_RAD = np.radians(1.5), np.radians(1.0)
TARGET_JITTER_M = 0.0005


@dataclass
class Demonstration:
    """One demonstration's truth: 250 Hz signals (SessionSignals-like arrays) and 30 fps scene state."""

    object_name: str
    user_id: str
    placement: Placement
    signals: object  # SessionSignals at SAMPLE_RATE_HZ (EMG, IMU, true finger forces, ...)
    frame_times_s: np.ndarray  # (F,) from the first sample
    keypoints_scene: np.ndarray  # (F, 21, 3) true landmarks
    elbow_scene: np.ndarray  # (F, 3)
    object_pose_scene: np.ndarray  # (F, 4, 4)
    target_pose_scene: np.ndarray  # (4, 4)
    pinch_pose_scene: np.ndarray  # (F, 4, 4) true pinch frame (the gripper pose a perfect retargeting gives)
    aperture_m: np.ndarray  # (F,) true pad gap
    seed: int

    @property
    def grip_force_n(self) -> np.ndarray:
        """(N,) the true f = mean(thumb, index) at 250 Hz."""
        return grip_force(self.signals.force_n)


@dataclass
class FrameObservation:
    """What the camera and the trackers report for one frame."""

    index: int
    rgb: np.ndarray  # (H, W, 3) uint8
    depth: np.ndarray  # (H, W) float32 metres
    keypoints: np.ndarray  # (21, 3) scene frame, NaN where dropped
    confidence: np.ndarray  # (21,)
    hand_valid: bool
    object_pose: np.ndarray  # (4, 4) tracked
    object_confidence: float
    target_pose: np.ndarray  # (4, 4) tracked


def _check_object(object_name):
    if object_name not in TABLE2_OBJECTS:
        raise ValueError(f"unknown object {object_name!r}; Table-2 objects are {', '.join(TABLE2_OBJECTS)}")


class _Timeline:
    """Keyframes of the pinch point (x, y, z, yaw) and the pad gap, joined by minimum-jerk segments; a key
    changes the named fields and holds the others."""

    def __init__(self):
        self.times, self.poses = [], []

    def key(self, time_s, **pose):
        previous = dict(self.poses[-1]) if self.poses else {}
        previous.update(pose)
        if self.times and time_s <= self.times[-1]:
            time_s = self.times[-1] + 1e-3
        self.times.append(float(time_s))
        self.poses.append(previous)

    def sample(self, t):
        """(n, 5) x, y, z, yaw, gap at times t."""
        values = np.array([[p[f] for f in ("x", "y", "z", "yaw", "gap")] for p in self.poses])
        return min_jerk(self.times, values, t)[0]


def _force_profile(t, timing, hold_n, peak_n):
    """Grip force f(t): 0 until contact, ramp to hold, squeeze bump, hold, release (min-jerk between keys)."""
    keys = [(timing("close") + CLOSE_DURATION_S, 0.0), (timing("hold"), hold_n)]
    if peak_n is not None:
        start = timing("squeeze")
        keys += [(start, hold_n), (start + timing.scale * SQUEEZE_RAMP_S, peak_n),
                 (start + timing.scale * (SQUEEZE_RAMP_S + SQUEEZE_DWELL_S), peak_n),
                 (start + timing.scale * (2 * SQUEEZE_RAMP_S + SQUEEZE_DWELL_S), hold_n)]
    keys += [(timing("open"), hold_n), (timing("open") + OPEN_DURATION_S * timing.scale, 0.0)]
    times, levels = zip(*keys)
    force, _, _ = min_jerk(times, np.array(levels), t)
    return np.where((t > keys[0][0]) & (t < keys[-1][0]), force[:, 0], 0.0)


class _Timing:
    """Plan times scaled by this demonstration's tempo and shifted by its lead-in."""

    def __init__(self, lead_in_s, scale):
        self.lead_in, self.scale = lead_in_s, scale
        self._plan = {"close": CLOSE_AT_S, "hold": HOLD_RAMP_END_S, "lift": LIFT_START_S, "lifted": LIFT_END_S,
                      "squeeze": SQUEEZE_START_S, "transport": SQUEEZE_END_S, "over_target": TRANSPORT_END_S,
                      "lowered": LOWER_END_S, "open": OPEN_AT_S, "retreat": RETREAT_START_S, "end": END_S}

    def __call__(self, name):
        return self.lead_in + self.scale * self._plan[name]


def _plan(user, object_name, seed, placement=None):
    """(rng, placement, timing, duration_s) of one demonstration: its first draws, cheap, so that where each
    demonstration of a stream lies is known without synthesising it (DemonstrationStream.spans)."""
    _check_object(object_name)
    if int(seed) != seed or seed < 0:
        raise ValueError(f"seed must be a non-negative integer, got {seed!r}")
    rng = np.random.default_rng([int(seed), user.seed, user.user_index, list(TABLE2_OBJECTS).index(object_name),
                                 0xDE40])
    placement = placement or draw_placement(rng)
    timing = _Timing(rng.uniform(*LEAD_IN_S), rng.uniform(*TEMPO_RANGE) * np.sqrt(user.tempo))
    return rng, placement, timing, timing("end") + rng.uniform(*TAIL_S)


def demonstration_samples(user, object_name, seed=0) -> int:
    """Length in samples of simulate_demonstration(user, object_name, seed) (placement drawn), without it."""
    return _num_samples(_plan(user, object_name, seed)[3])


def _num_samples(duration_s: float) -> int:
    return int(np.ceil(duration_s * SAMPLE_RATE_HZ))


def simulate_demonstration(user, object_name, seed=0, layout="anatomical", mains_hz=60.0,
                           placement=None) -> Demonstration:
    """The truth of one demonstration by `user` (a UserProfile) with `object_name`; seeded and reproducible.
    placement None draws one with task.draw_placement."""
    rng, placement, timing, duration = _plan(user, object_name, seed, placement)
    obj = TABLE2_OBJECTS[object_name]
    hand = PinchHand(user.hand_scale)
    hold_n = obj.hold_force_n * float(rng.normal(1.0, FORCE_VARIABILITY))
    peak_n = None if obj.squeeze_force_n is None else obj.squeeze_force_n * float(rng.normal(1.0, FORCE_VARIABILITY))
    grip_offset = rng.normal(0.0, GRASP_OFFSET_SIGMA_M)  # along the object's y
    grip_yaw = float(placement.object_yaw + rng.normal(0.0, GRASP_YAW_SIGMA_RAD))

    # The pinch point's path. At the grasp it is GRASP_HEIGHT_M above the object's base, offset along the
    # object's y; the object then moves rigidly with the pinch frame until it is released on the target.
    yaw = placement.object_yaw
    across = np.array([-np.sin(yaw), np.cos(yaw)])
    grasp_xy = np.asarray(placement.object_xy) + grip_offset * across
    place_xy = np.asarray(placement.target_xy) + grip_offset * across
    start_xy = np.asarray(START_XY_M) + rng.uniform(-START_OFFSET_M, START_OFFSET_M, 2)
    start_z = rng.uniform(*START_HEIGHT_RANGE_M)
    preshape = obj.contact_width_mm / 1000.0 + PRESHAPE_CLEARANCE_M + rng.normal(0.0, 0.002)
    contact_gap = obj.contact_width_mm / 1000.0
    path = _Timeline()
    path.key(0.0, x=start_xy[0], y=start_xy[1], z=start_z, yaw=0.0, gap=k.REST_APERTURE_M)
    path.key(timing.lead_in, gap=k.REST_APERTURE_M)
    path.key(timing("close") - 0.1 * timing.scale, x=grasp_xy[0], y=grasp_xy[1], z=GRASP_HEIGHT_M, yaw=grip_yaw,
             gap=preshape)
    path.key(timing("close"))
    path.key(timing("close") + CLOSE_DURATION_S, gap=contact_gap)
    path.key(timing("lift"))
    path.key(timing("lifted"), z=GRASP_HEIGHT_M + LIFT_M)
    path.key(timing("transport"))
    path.key(timing("over_target"), x=place_xy[0], y=place_xy[1])
    path.key(timing("lowered"), z=GRASP_HEIGHT_M + PLACE_CLEARANCE_M)
    path.key(timing("open") + OPEN_DURATION_S * timing.scale)
    path.key(timing("open") + (OPEN_DURATION_S + RELEASE_OPENING_S) * timing.scale, gap=preshape)
    path.key(timing("retreat"))
    path.key(timing("end"), z=start_z, gap=k.REST_APERTURE_M)
    path.key(duration)

    n = _num_samples(duration)
    t = np.arange(n) / SAMPLE_RATE_HZ
    value = path.sample(t)
    force = _force_profile(t, timing, hold_n, peak_n)
    force *= 1.0 + _fluctuation(rng, n, _FORCE_WOBBLE_SOS, FORCE_WOBBLE)[:, 0] \
        + _fluctuation(rng, n, _FORCE_TREMOR_SOS, FORCE_TREMOR)[:, 0]
    force = np.maximum(force, 0.0)
    # While the pads press, the gap is where the object pushes back with f (the robot world's curve).
    pressed_gap = np.array([obj.aperture_at(f) for f in force]) / 1000.0
    gap = np.where(force > 0.0, pressed_gap, value[:, 4])
    held = (t >= timing("close") + CLOSE_DURATION_S) & (t < timing("open") + OPEN_DURATION_S * timing.scale)

    pinch = np.zeros((n, 4, 4))
    pinch[:, :3, :3] = Rotation.from_euler("z", value[:, 3:4]).as_matrix() @ np.diag([1.0, -1.0, -1.0])
    pinch[:, :3, 3] = value[:, :3]
    pinch[:, 3, 3] = 1.0
    wrist = hand.wrist_pose(pinch)
    wrist_position = wrist[:, :3, 3]
    wrist_acceleration = np.gradient(np.gradient(wrist_position, axis=0), axis=0) * SAMPLE_RATE_HZ**2

    reach_yaw = np.arctan2(wrist_position[:, 1] - SHOULDER_XY_M[1], wrist_position[:, 0] - SHOULDER_XY_M[0])
    deviation = np.clip((reach_yaw - value[:, 3] + np.pi) % (2 * np.pi) - np.pi, -WRIST_DEVIATION_RAD,
                        WRIST_DEVIATION_RAD)
    forearm_yaw = value[:, 3] + deviation
    forearm_pitch = FOREARM_PITCH_RAD + rng.normal(0.0, 0.05) - 0.8 * (wrist_position[:, 2] - 0.14)
    roll = rng.normal(0.0, FOREARM_ROLL_SIGMA_RAD) + 0.05 * np.sin(2 * np.pi * t / duration)
    euler = np.stack([roll, forearm_pitch, forearm_yaw], axis=1)
    along = np.stack([np.cos(forearm_pitch) * np.cos(forearm_yaw), np.cos(forearm_pitch) * np.sin(forearm_yaw),
                      -np.sin(forearm_pitch)], axis=1)
    elbow = wrist_position - FOREARM_LENGTH_M * hand.scale * along

    # The object: on the table until grasped, then rigidly in the pinch frame, then on the table at the target.
    object_pose = np.repeat(placement.object_pose()[None], n, axis=0)
    grasp_index = int(np.argmax(held)) if held.any() else n
    release_index = n - int(np.argmax(held[::-1])) if held.any() else n
    if held.any():
        object_in_pinch = np.linalg.inv(pinch[grasp_index]) @ placement.object_pose()
        object_pose[grasp_index:release_index] = pinch[grasp_index:release_index] @ object_in_pinch
        placed = object_pose[release_index - 1].copy()
        placed[2, 3] = 0.0
        object_pose[release_index:] = placed

    finger_force = np.zeros((n, len(FINGERS)))
    finger_force[:, [FINGERS.index(finger) for finger in GRIP_FINGERS]] = force[:, None]
    episode = Episode(action=ACTION, gesture=GESTURE, object_name=object_name, object_weight_kg=obj.mass_kg,
                      force_n=finger_force, position_m=wrist_position, acceleration_mps2=wrist_acceleration,
                      euler_rad=euler, roll_acceleration_rads2=np.gradient(np.gradient(roll)) * SAMPLE_RATE_HZ**2,
                      aperture_m=gap, aperture_speed_mps=np.gradient(gap) * SAMPLE_RATE_HZ, held=held,
                      object_position_m=object_pose[:, :3, 3] + np.array([0.0, 0.0, GRASP_HEIGHT_M]))
    engine = _Engine(user, layout, int(seed), mains_hz)
    arrays, labels = engine.synthesize(episode)
    signals = engine.signals(arrays, labels, 0)

    frame_times = np.arange(int(duration * CAMERA_FPS)) / CAMERA_FPS
    frames = np.minimum(np.rint(frame_times * SAMPLE_RATE_HZ).astype(int), n - 1)
    keypoints = hand.keypoints(wrist[frames], gap[frames])
    target = placement.target_pose()
    return Demonstration(object_name=object_name, user_id=user.user_id, placement=placement, signals=signals,
                         frame_times_s=frames / SAMPLE_RATE_HZ, keypoints_scene=keypoints, elbow_scene=elbow[frames],
                         object_pose_scene=object_pose[frames], target_pose_scene=target,
                         pinch_pose_scene=pinch[frames], aperture_m=gap[frames], seed=int(seed))


class DemonstrationStream(EpisodeStream):
    """Endless demonstrations of one object, back to back (each a new placement, tempo and force, its own lead-in
    and tail as the rest between): what the band's emulators stream for `forceband collect --emulate --object`.
    Demonstration k is simulate_demonstration(user, object_name, seed * DEMOS_PER_SEED + k), so the same
    (user, object, seed) gives the same stream in every process."""

    DEMOS_PER_SEED = 1_000_000

    def __init__(self, user, object_name, layout="anatomical", seed=0, mains_hz=60.0):
        _check_object(object_name)
        if int(seed) != seed or seed < 0:
            raise ValueError(f"seed must be a non-negative integer, got {seed!r}")
        super().__init__()
        self.user, self.object_name, self.layout, self.seed, self.mains_hz = user, object_name, layout, int(seed), \
            float(mains_hz)

    def demonstration(self, k: int) -> Demonstration:
        """The stream's k-th demonstration (whole: its signals and its scene)."""
        return simulate_demonstration(self.user, self.object_name, seed=self._demonstration_seed(k),
                                      layout=self.layout, mains_hz=self.mains_hz)

    def spans(self):
        """Yields (k, first sample, stop sample) of demonstrations k = 0, 1, ... in stream samples: where each
        whole demonstration lies, for a recorder that cuts one episode per demonstration. Apart from read(),
        so another thread may iterate it while the stream is read."""
        start = 0
        for k in itertools.count():
            stop = start + demonstration_samples(self.user, self.object_name, self._demonstration_seed(k))
            yield k, start, stop
            start = stop

    def _demonstration_seed(self, k: int) -> int:
        return self.seed * self.DEMOS_PER_SEED + int(k)

    def _next_episode(self):
        signals = self.demonstration(len(self.episodes)).signals
        arrays = {name: getattr(signals, name) for name in _PER_SAMPLE}
        labels = dict(action=signals.action, gesture=signals.gesture, object_name=signals.object_name,
                      object_weight_kg=signals.object_weight_kg)
        return arrays, labels

    def _signals(self, arrays, labels, first_sample_index):
        return stream_signals(self.user, self.layout, self.seed, arrays, labels, first_sample_index)


class DemonstrationScene:
    """What the camera and the trackers see of a DemonstrationStream, by stream time: frame_at(t_s) is the
    observation (observe) of the demonstration frame playing t_s after the stream's first sample, so a camera
    process started with the band emulators' epoch shows the demonstration they stream. Times only move forward
    (a live camera); frames between two calls are rendered too, so the tracker noise is the same at any rate."""

    def __init__(self, stream: DemonstrationStream, camera, observation_seed: int = 0):
        self._stream, self._camera, self._observation_seed = stream, camera, int(observation_seed)
        self._count, self._start, self._end = -1, 0, 0
        self.demo, self._frames, self._seen = None, None, None

    def _next_demonstration(self):
        self._count += 1
        self.demo = self._stream.demonstration(self._count)
        self._start, self._end = self._end, self._end + len(self.demo.signals)
        self._frames, self._seen = observe(self.demo, self._camera, self._observation_seed), None

    def frame_at(self, t_s: float) -> FrameObservation:
        sample = max(int(t_s * SAMPLE_RATE_HZ), 0)
        while sample >= self._end:
            self._next_demonstration()
        local_s = (sample - self._start) / SAMPLE_RATE_HZ
        index = int(np.clip(np.searchsorted(self.demo.frame_times_s, local_s, side="right") - 1, 0,
                            len(self.demo.frame_times_s) - 1))
        while self._seen is None or self._seen.index < index:
            self._seen = next(self._frames)
        return self._seen


def _noisy_pose(pose, rng, bias_xy, bias_yaw, jitter_m, angle_jitter_rad):
    noisy = pose.copy()
    noisy[:3, 3] += np.r_[bias_xy, 0.0] + rng.normal(0.0, jitter_m, 3)
    turn = Rotation.from_rotvec(rng.normal(0.0, angle_jitter_rad, 3) + np.array([0.0, 0.0, bias_yaw]))
    noisy[:3, :3] = turn.as_matrix() @ pose[:3, :3]
    return noisy


def observe(demo: Demonstration, camera, seed=0):
    """Yields a FrameObservation per camera frame: the rendered view (with the arm) and tracker-like noise on
    the keypoints and object poses. Seeded: the same demonstration and seed give the same observations."""
    from forceband_driver.scene_render import HumanArm, project, render_scene

    rng = np.random.default_rng([int(seed), demo.seed, list(TABLE2_OBJECTS).index(demo.object_name), 0x0B5E])
    count = len(demo.frame_times_s)
    drift = _fluctuation(rng, count, _DRIFT_SOS, KEYPOINT_DRIFT_M)[:, :3]
    dropped = np.zeros(count, dtype=bool)
    frame = 0
    while frame < count:
        if rng.random() < HAND_DROPOUT_RATE_PER_FRAME:
            length = int(rng.integers(HAND_DROPOUT_FRAMES[0], HAND_DROPOUT_FRAMES[1] + 1))
            dropped[frame:frame + length] = True
            frame += length
        frame += 1
    object_bias = rng.normal(0.0, OBJECT_BIAS_M, 2)
    object_yaw_bias = rng.normal(0.0, OBJECT_YAW_BIAS_RAD)
    landmarks = len(HAND_LANDMARKS)
    for index in range(count):
        truth = demo.keypoints_scene[index]
        rgb, depth = render_scene(camera, demo.object_name, demo.object_pose_scene[index], demo.target_pose_scene,
                                  HumanArm(truth, demo.elbow_scene[index]))
        _, scene_depth = render_scene(camera, demo.object_name, demo.object_pose_scene[index], None, None)
        pixels = project(camera, truth)
        landmark_depth = camera.to_camera(truth)[:, 2]
        inside = np.isfinite(pixels).all(axis=1) & (pixels[:, 0] >= 0) & (pixels[:, 0] < camera.width - 0.5) \
            & (pixels[:, 1] >= 0) & (pixels[:, 1] < camera.height - 0.5)
        rows, columns = (np.rint(np.nan_to_num(pixels[:, axis])).astype(int) for axis in (1, 0))
        object_depth = scene_depth[np.clip(rows, 0, camera.height - 1), np.clip(columns, 0, camera.width - 1)]
        occluded = ~inside | (object_depth < landmark_depth - OCCLUSION_MARGIN_M)
        jitter = KEYPOINT_JITTER_M * np.where(occluded, OCCLUDED_JITTER_FACTOR, 1.0)[:, None]
        keypoints = truth + drift[index] + jitter * rng.standard_normal((landmarks, 3))
        confidence = np.clip(rng.normal(0.9, 0.04, landmarks), 0.0, 1.0)
        confidence[occluded] = rng.uniform(*OCCLUDED_CONFIDENCE, int(occluded.sum()))
        lost = occluded & (rng.random(landmarks) < OCCLUDED_DROP_PROBABILITY)
        keypoints[lost], confidence[lost] = np.nan, 0.0
        if dropped[index]:
            keypoints[:], confidence[:] = np.nan, 0.0
        object_pose = _noisy_pose(demo.object_pose_scene[index], rng, object_bias, object_yaw_bias, OBJECT_JITTER_M,
                                  OBJECT_ANGLE_JITTER_RAD)
        target_pose = _noisy_pose(demo.target_pose_scene, rng, np.zeros(2), 0.0, TARGET_JITTER_M, 0.0)
        yield FrameObservation(index=index, rgb=rgb, depth=depth, keypoints=keypoints.astype(np.float32),
                               confidence=confidence.astype(np.float32), hand_valid=not dropped[index],
                               object_pose=object_pose, object_confidence=float(np.clip(rng.normal(0.95, 0.02), 0, 1)),
                               target_pose=target_pose)


_DRIFT_SOS = signal.butter(2, 1.0, "lowpass", fs=CAMERA_FPS, output="sos")
