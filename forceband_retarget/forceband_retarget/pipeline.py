"""Demonstration bags -> an episode set (`forceband retarget`): per bag, the hand keypoints become a gripper track
(forceband_retarget.gripper), EMG2Force's finger forces the grip force f = mean(thumb, index) at each frame's
stamp, the object poses the entity tokens, and the video the embodiment-agnostic observation
(forceband_retarget.visual); one episode per bag, sampled at `fps` from the camera's frames.

Everything is computed at the camera rate first (gap filling and smoothing want every frame) and sampled after.
A frame is valid only when the gripper track, the force, the object and target poses and the next frame's
action are all there; everything else is kept in the episode, marked invalid.
"""
import pathlib
from dataclasses import dataclass

import numpy as np

from forceband_driver.schema import (FRAME_CAMERA, SAMPLE_RATE_HZ, TARGET_NAME, TOPIC_FINGER_FORCES_ESTIMATED,
                                     TOPIC_HAND_KEYPOINTS)
from forceband_retarget.gripper import (PRESHAPE_MARGIN_MM, VERTICAL_APPROACH_M, action_targets, grasp_frame,
                                        preshape, retarget_frames, vertical_approach)

LABEL_FIRST = "label it first: forceband label IN OUT --model CKPT"
FORCE_SOURCES = ("estimate", "truth")
TASK_TEXT = "pick, squeeze and place the {object}"
TARGET_MARK_M = 0.08
"""Side of the square drawn on the table at the place target."""
KEYPOINT_FRAMES = {"scene": "scene", "camera": "camera", FRAME_CAMERA: "camera", "base": "base"}
"""header.frame_id of keypoints / object poses -> the scene.yaml frame they are expressed in."""
MASK_MIN_LANDMARKS = 12
MASK_SEARCH_S = 0.3
MASK_GROWTH_PX_PER_FRAME = 3
"""A frame with fewer than MASK_MIN_LANDMARKS tracked landmarks (or no wrist) is masked with the nearest tracked
frame's keypoints up to MASK_SEARCH_S away, dilated MASK_GROWTH_PX_PER_FRAME more per camera frame between them."""


CONTACT_GATE_M = 0.02
"""f is kept only where the pinch point is level with the object's box and within this of it (contact_gate);
20 mm covers the tracker's object-pose bias and keypoint jitter (a few mm) with room to spare."""
CONTACT_APERTURE_MM = 6.0
"""...and where the fingers are no more than this wider apart than the object (contact_gate): pads on its faces.
On the reduced Table-2 run's 30 demonstrations (out/table2_r6) 6 mm gated none of the 1814 frames with a true
force and 4 mm one (the smoothed finger gap lags the touch); a real tracker's few mm of jitter fit inside."""


class RetargetError(ValueError):
    """A bag that cannot become an episode as given; the message names the bag and what to do."""


@dataclass(frozen=True)
class RetargetOptions:
    fps: int = 10
    force_source: str = "estimate"
    hand: str = "right"
    mask_dir: str | None = None
    """Folder of SAM2 mask files <bag name>.masks.npz (visual.Sam2MaskFile); None = masks from the keypoints."""
    contact_gate_m: float | None = CONTACT_GATE_M
    """f = 0 where the pinch point cannot be on the object's faces (contact_gate); None keeps every label."""
    contact_aperture_mm: float | None = CONTACT_APERTURE_MM
    """f = 0 where the fingers are wider apart than the object's width + this (contact_gate); None: the pinch point
    alone decides."""
    vertical_approach_m: float | None = VERTICAL_APPROACH_M
    """The jaws come straight down onto the grasp point over its last vertical_approach_m (gripper.grasp_frame,
    gripper.vertical_approach); None keeps the hand's path."""
    preshape_margin_mm: float | None = PRESHAPE_MARGIN_MM
    """As they come down onto the grasp point the jaws open this much wider than the fingers (gripper.preshape);
    None keeps the hand's aperture throughout."""


def _nearest(sorted_stamps, query) -> np.ndarray:
    """Index of the nearest of `sorted_stamps` (non-empty, ascending) to each query stamp."""
    position = np.clip(np.searchsorted(sorted_stamps, query), 1, max(len(sorted_stamps) - 1, 1))
    before = np.maximum(position - 1, 0)
    after = np.minimum(position, len(sorted_stamps) - 1)
    return np.where(np.abs(sorted_stamps[before] - query) <= np.abs(sorted_stamps[after] - query), before, after)


def sample_frames(stamps_ns, fps: int) -> np.ndarray:
    """Indices of the camera frames (ascending stamps) nearest to a regular `fps` grid from the first frame on."""
    stamps_ns = np.asarray(stamps_ns, dtype=np.int64)
    if len(stamps_ns) == 0:
        return np.zeros(0, dtype=int)
    period_ns = 1e9 / fps
    grid = stamps_ns[0] + np.arange(int((stamps_ns[-1] - stamps_ns[0]) // period_ns) + 1) * period_ns
    return np.unique(_nearest(stamps_ns, grid))


def match_rows(row_stamps_ns, frame_stamps_ns, tolerance_ns) -> np.ndarray:
    """For each frame stamp, the index of the row stamped within `tolerance_ns` of it (nearest), else -1."""
    rows = np.asarray(row_stamps_ns, dtype=np.int64)
    frames = np.asarray(frame_stamps_ns, dtype=np.int64)
    if len(rows) == 0:
        return np.full(len(frames), -1)
    order = np.argsort(rows, kind="stable")
    pick = _nearest(rows[order], frames)
    found = np.abs(rows[order][pick] - frames) <= tolerance_ns
    return np.where(found, order[pick], -1)


def force_on_grid(sample_stamps_ns, grip_force_n, query_stamps_ns) -> np.ndarray:
    """Grip force interpolated at the query stamps (any shape); NaN outside the samples or across a gap in them."""
    stamps = np.asarray(sample_stamps_ns, dtype=np.int64)
    force = np.asarray(grip_force_n, dtype=float)
    query = np.asarray(query_stamps_ns, dtype=np.int64)
    if len(stamps) < 2:
        return np.full(query.shape, np.nan)
    base = stamps[0]
    values = np.interp((query - base).astype(float), (stamps - base).astype(float), force)
    position = np.clip(np.searchsorted(stamps, query), 1, len(stamps) - 1)
    span = stamps[position] - stamps[position - 1]
    period_ns = 1e9 / SAMPLE_RATE_HZ
    outside = (query < stamps[0]) | (query > stamps[-1]) | (span > 2.5 * period_ns)
    values[outside] = np.nan
    return values


def force_windows(sample_stamps_ns, grip_force_n, frame_stamps_ns, fps: int) -> np.ndarray:
    """(T, W) grip force at 250 Hz over each frame's interval (1 / fps), oldest first, ending at the frame's
    stamp (the last column is f_t)."""
    window = int(round(SAMPLE_RATE_HZ / fps))
    offsets = (np.arange(window)[::-1] * (1e9 / SAMPLE_RATE_HZ)).astype(np.int64)
    query = np.asarray(frame_stamps_ns, dtype=np.int64)[:, None] - offsets[None, :]
    return force_on_grid(sample_stamps_ns, grip_force_n, query)


def _frame_of(frame_id: str, stream: str, bag) -> str:
    if frame_id not in KEYPOINT_FRAMES:
        raise RetargetError(f"{bag}: {stream} are in frame {frame_id!r}; retargeting reads {sorted(KEYPOINT_FRAMES)} "
                            f"(scene.yaml frames): re-run the tracker with one of those frame ids")
    return KEYPOINT_FRAMES[frame_id]


def _overlap_or_fail(stamps_ns, frame_stamps_ns, stream: str, bag, tolerance_ns) -> None:
    if len(stamps_ns) == 0 or (match_rows(stamps_ns, frame_stamps_ns, tolerance_ns) < 0).all():
        span = (f"{int(np.min(stamps_ns))}..{int(np.max(stamps_ns))} ns" if len(stamps_ns) else "no messages")
        raise RetargetError(f"{bag}: the {stream} times ({span}) do not overlap the camera frames "
                            f"({int(frame_stamps_ns[0])}..{int(frame_stamps_ns[-1])} ns): the file belongs to another "
                            f"recording or its clock is off; re-run the tracker on this bag's video")


def true_grip_force(bag, fps: int):
    """The simulator's true f = mean(thumb, index) at the frames an episode of `bag` holds (the same sampling of
    the same camera stamps as retarget_bag), from <bag>.truth.npz; None when the bag has no truth file."""
    from forceband_driver.schema import FINGERS

    from forceband_bags.demos import truth_path

    path = truth_path(bag)
    if not path.is_file():
        return None
    with np.load(path) as truth:
        frame_stamps = truth["frame_time_ns"]
        stamps, force = truth["force_time_ns"], truth["finger_force_n"]
    grip = force[:, [FINGERS.index("thumb"), FINGERS.index("index")]].mean(axis=1)
    return force_on_grid(stamps, grip, frame_stamps[sample_frames(frame_stamps, fps)])


def grip_force_source(bag, recording, force_source: str):
    """(sample stamps (N,), f = mean(thumb, index) (N,)) from EMG2Force's labels or, for the ablation only, the
    simulator's truth file."""
    from forceband_driver.schema import FINGERS

    if force_source == "estimate":
        if recording.finger_forces is None:
            raise RetargetError(f"{bag}: no {TOPIC_FINGER_FORCES_ESTIMATED} in this bag: {LABEL_FIRST}")
        return recording.finger_forces.stamps_ns, recording.finger_forces.grip_force_n.astype(float)
    if force_source == "truth":
        from forceband_bags.demos import truth_path

        path = truth_path(bag)
        try:
            with np.load(path) as truth:
                stamps, force = truth["force_time_ns"], truth["finger_force_n"]
        except FileNotFoundError:
            raise RetargetError(f"{bag}: --force-source truth needs the simulator's {path} (only synthetic "
                                f"demonstrations have one)") from None
        except KeyError as error:
            raise RetargetError(f"{path}: no {error} array (a truth file has force_time_ns and "
                                f"finger_force_n)") from None
        return np.asarray(stamps, np.int64), force[:, [FINGERS.index("thumb"), FINGERS.index("index")]].mean(axis=1)
    raise RetargetError(f"force source {force_source!r} is not one of {FORCE_SOURCES}")


def object_box_m(name: str):
    """(x, y, z) extents of a Table-2 object's box: its width across the jaws and the look the synthetic
    demonstrator renders it with (forceband_driver.scene_render.OBJECT_LOOKS; a cylinder's box is its diameter
    square); None for an object of another lab's scene (only its pose's origin is known)."""
    from forceband_driver.objects import OBJECTS
    from forceband_driver.scene_render import OBJECT_LOOKS

    if name not in OBJECTS or name not in OBJECT_LOOKS:
        return None
    width, look = OBJECTS[name].contact_width_mm / 1000.0, OBJECT_LOOKS[name]
    return width, look.depth_m if look.shape == "box" else width, look.height_m


def object_keypoints(name: str, pose_scene) -> np.ndarray:
    """(9, 3) scene keypoints of a Table-2 object's box (visual.box_keypoints, object_box_m), or (1, 3) for an
    object of another lab's scene."""
    from forceband_retarget.visual import box_keypoints

    pose_scene = np.asarray(pose_scene, dtype=float)
    box = object_box_m(name)
    return pose_scene[None, :3, 3] if box is None else box_keypoints(pose_scene, box)


def contact_gate(pinch_scene, object_name: str, object_pose_scene, margin_m: float, opening_mm=None,
                 aperture_margin_mm: float | None = None) -> np.ndarray:
    """(T,) bool: where the pads can be on the object's faces, i.e. the pinch point (T, 3) is level with the
    object's box (between its bottom and its top) and within margin_m of it across (its pose (T, 4, 4): bottom
    centre on the table), and, given the finger gap opening_mm (T,), the fingers are no more than
    aperture_margin_mm wider apart than the object. A grip force needs a touch: EMG2Force reads forearm activity,
    which reaching, carrying and opening the hand raise too, so a label away from the object is its error (the
    robot's fingertip sensors read 0 there, and the hand token carries what they read). A hand descending on the
    object opens the gate only once its pads straddle it and close on it: a hand opened over the object before
    the grasp or after the release is not touching it. True where it cannot be decided (an object of unknown
    size, a NaN pose, pinch point or finger gap): the label stays."""
    pinch = np.asarray(pinch_scene, dtype=float)
    pose = np.asarray(object_pose_scene, dtype=float)
    box = object_box_m(object_name)
    if box is None:
        return np.ones(len(pinch), dtype=bool)
    sx, sy, sz = box
    local = np.einsum("tji,tj->ti", pose[:, :3, :3], pinch - pose[:, :3, 3])
    across = np.linalg.norm(local[:, :2] - np.clip(local[:, :2], [-sx / 2, -sy / 2], [sx / 2, sy / 2]), axis=1)
    away = (across > margin_m) | (local[:, 2] > sz) | (local[:, 2] < -margin_m)
    if opening_mm is not None and aperture_margin_mm is not None:
        away |= np.asarray(opening_mm, dtype=float) > 1000.0 * sx + aperture_margin_mm
    return ~away


def observation_keypoints_px(camera, object_name: str, object_pose_scene, target_pose_scene) -> list:
    """The keypoint groups observation_image draws, in camera pixels: the object's (object_keypoints) and the
    corners and centre of a TARGET_MARK_M square at the place target. The robot's observation calls this too."""
    from forceband_retarget.visual import box_keypoints, projection_of

    projection = projection_of(camera)
    return [projection.project(object_keypoints(object_name, object_pose_scene)),
            projection.project(box_keypoints(target_pose_scene, (TARGET_MARK_M, TARGET_MARK_M, 0.0)))]


def keypoint_arm_mask(camera, points, stamps_ns, index: int):
    """The arm mask of camera frame `index` from the hand keypoints of every frame (F, 21, 3) scene frame: its
    own when enough landmarks were tracked, else the nearest tracked frame's up to MASK_SEARCH_S away, dilated
    MASK_GROWTH_PX_PER_FRAME more per camera frame between them (the hand moved since); None when none is near."""
    from forceband_retarget.visual import PALM_MARGIN_PX, human_arm_mask

    stamps_ns = np.asarray(stamps_ns, dtype=np.int64)
    finite = np.isfinite(points).all(axis=2)
    tracked = np.flatnonzero(finite[:, 0] & (finite.sum(axis=1) >= MASK_MIN_LANDMARKS))
    if len(tracked) == 0:
        return None
    nearest = tracked[np.argmin(np.abs(stamps_ns[tracked] - stamps_ns[index]))]
    away_ns = abs(int(stamps_ns[nearest]) - int(stamps_ns[index]))
    if away_ns > MASK_SEARCH_S * 1e9:
        return None
    period_ns = float(np.median(np.diff(stamps_ns))) if len(stamps_ns) > 1 else 1e9 / 30
    return human_arm_mask(camera, points[nearest],
                          margin_px=PALM_MARGIN_PX + int(round(MASK_GROWTH_PX_PER_FRAME * away_ns / period_ns)))


def retarget_bag(bag, scene, options: RetargetOptions = RetargetOptions()):
    """One demonstration bag -> episodes.Episode (raises RetargetError naming the bag on bad input)."""
    from forceband_bags.dataset import DatasetError
    from forceband_bags.demos import read_demo
    from forceband_retarget.episodes import Episode
    from forceband_retarget.keypoints import sorted_track
    from forceband_retarget.tokens import build_tokens
    from forceband_retarget.visual import Sam2MaskFile, observation_image, projection_of

    bag = pathlib.Path(bag)
    try:
        recording = read_demo(bag)
    except DatasetError as error:
        raise RetargetError(str(error)) from None
    samples_stamps, grip_force = grip_force_source(bag, recording, options.force_source)
    frames = recording.frames
    if len(frames) < 2:
        raise RetargetError(f"{bag}: fewer than two camera frames: nothing to retarget")
    if recording.hand_keypoints is None:
        raise RetargetError(f"{bag}: no hand keypoints (/forceband/hand_keypoints): run hand_tracker_node on the "
                            f"video (or import a keypoint file) first")
    if recording.object_poses is None:
        raise RetargetError(f"{bag}: no object poses (/forceband/object_poses): run object_tracker_node first")
    object_name = str(recording.session.get("object_name") or "")
    if not object_name:
        raise RetargetError(f"{bag}: the session metadata names no object_name")
    scene.check_object(object_name, str(bag))
    for name in recording.object_poses.poses:
        scene.check_object(name, str(bag))
    for name in (object_name, TARGET_NAME):
        if name not in recording.object_poses.poses:
            raise RetargetError(f"{bag}: the object poses never report {name!r} (they have "
                                f"{sorted(recording.object_poses.poses)})")

    camera_period_ns = float(np.median(np.diff(frames.stamps_ns)))
    tolerance_ns = camera_period_ns / 2
    if options.fps * camera_period_ns > 1.01e9:
        raise RetargetError(f"{bag}: --fps {options.fps} is faster than the camera ({1e9 / camera_period_ns:.1f} "
                            f"frames/s): choose at most that")
    # keypoints at every camera frame, in the scene frame (a frame without its hand's row: NaN, confidence 0)
    bag_track = recording.hand_keypoints
    keypoints = sorted_track(bag_track.stamps_ns, bag_track.points, bag_track.confidence, bag_track.hand,
                             bag_track.valid, bag_track.frame_id, bag_track.source, f"{bag} {TOPIC_HAND_KEYPOINTS}")
    keypoints = keypoints.select_hand(options.hand)
    keypoints.check_overlap(frames.stamps_ns, f"the camera frames of {bag}")
    _overlap_or_fail(recording.object_poses.stamps_ns, frames.stamps_ns, "object pose", bag, tolerance_ns)
    _overlap_or_fail(samples_stamps, frames.stamps_ns, "finger force", bag, 1e9 / SAMPLE_RATE_HZ * 2 + tolerance_ns)
    points, confidence, tracker_valid = keypoints.at_frames(frames.stamps_ns, int(tolerance_ns))
    points = scene.move_points(points, _frame_of(keypoints.frame_id, "hand keypoints", bag), "scene")
    track = retarget_frames(points, confidence, stamps_ns=frames.stamps_ns, tracker_valid=tracker_valid)

    poses = recording.object_poses
    pose_frame = _frame_of(poses.frame_id, "object poses", bag)
    pose_match = match_rows(poses.stamps_ns, frames.stamps_ns, tolerance_ns)

    def entity_pose(name):
        out = np.full((len(frames), 4, 4), np.nan)
        found = pose_match >= 0
        out[found] = scene.move_poses(poses.poses[name][pose_match[found]], pose_frame, "scene")
        return out

    object_pose, target_pose = entity_pose(object_name), entity_pose(TARGET_NAME)
    hand_track = track
    approach_shift = np.zeros(len(frames))
    reshaped = options.vertical_approach_m is not None or options.preshape_margin_mm is not None
    grasp = grasp_frame(track, object_pose) if reshaped else None
    if grasp is not None and options.vertical_approach_m is not None:
        track, approach_shift = vertical_approach(track, grasp, options.vertical_approach_m)
    if grasp is not None and options.preshape_margin_mm is not None:
        track = preshape(track, grasp, options.preshape_margin_mm, options.vertical_approach_m or VERTICAL_APPROACH_M)

    chosen = sample_frames(frames.stamps_ns, options.fps)
    stamps = frames.stamps_ns[chosen]
    window = force_windows(samples_stamps, grip_force, stamps, options.fps)
    sub_track = type(track)(*(np.asarray(value)[chosen] for value in
                              (track.pose, track.aperture, track.opening_mm, track.valid, track.interpolated)))
    touching = np.ones(len(chosen), dtype=bool)
    aperture_margin_mm = options.contact_aperture_mm if options.contact_gate_m is not None else None
    if options.contact_gate_m is not None:
        touching = contact_gate(hand_track.pose[chosen, :3, 3], object_name, object_pose[chosen],
                                options.contact_gate_m, hand_track.opening_mm[chosen], aperture_margin_mm)
        window = np.where(touching[:, None], window, 0.0)
    force = window[:, -1]
    state = action_targets(sub_track, force, scene.T_base_scene)
    action = np.vstack([state[1:], state[-1:]])
    tokens = build_tokens(sub_track.pose, sub_track.aperture, force,
                          [("object", object_pose[chosen]), ("target", target_pose[chosen])])
    valid = (sub_track.valid & np.isfinite(window).all(axis=1) & np.isfinite(state).all(axis=1)
             & np.isfinite(action).all(axis=1) & np.isfinite(tokens).all(axis=(1, 2)))

    projection = projection_of(scene)
    masks = Sam2MaskFile(pathlib.Path(options.mask_dir) / f"{bag.name}.masks.npz",
                         frame_period_ns=int(camera_period_ns)) if options.mask_dir else None
    images = np.zeros((len(chosen), 96, 128, 3), np.uint8)
    for row, index in enumerate(chosen):
        frame = frames.decode(int(index))
        if frame.shape[:2] != (projection.height, projection.width):
            raise RetargetError(f"{bag}: camera frames are {frame.shape[1]}x{frame.shape[0]}, the scene's intrinsics "
                                f"{scene.path} are for {projection.width}x{projection.height}: use the scene.yaml of "
                                f"this camera")
        arm = (masks.mask(int(frames.stamps_ns[index])) if masks is not None
               else keypoint_arm_mask(projection, points, frames.stamps_ns, int(index)))
        keypoints_px = observation_keypoints_px(projection, object_name, object_pose[index], target_pose[index])
        images[row] = observation_image(frame, arm, projection, sub_track.pose[row], sub_track.aperture[row],
                                        keypoints_px)
    session = recording.session
    metadata = {"object": object_name, "user": str(session.get("user_id", "")), "source_bag": str(bag),
                "session_task": str(session.get("task", "")), "hand": options.hand,
                "force_source": options.force_source, "contact_gate_m": options.contact_gate_m or 0.0,
                "contact_aperture_mm": aperture_margin_mm or 0.0,
                "force_gated_frames": int((~touching).sum()),
                "vertical_approach_m": (options.vertical_approach_m or 0.0) if grasp is not None else 0.0,
                "preshape_margin_mm": (options.preshape_margin_mm or 0.0) if grasp is not None else 0.0,
                "approach_shift_max_mm": float(1000.0 * approach_shift.max()),
                "duration_s": float((stamps[-1] - stamps[0]) / 1e9),
                "start_ns": int(stamps[0])}
    return Episode(images=images, tokens=tokens, state=state, action=action, force_window=window, valid=valid,
                   task=TASK_TEXT.format(object=object_name.replace("_", " ")), metadata=metadata)


def retarget_bags(bags, out, scene_path, options: RetargetOptions = RetargetOptions(), overwrite: bool = False,
                  progress: bool = True) -> dict:
    """Every bag -> one episode of the set at `out` (written whole or not at all). Returns a summary. Truth files
    among the paths (simulate-demos writes one beside each bag) are passed over, so `demos/*` works."""
    from tqdm import tqdm

    from forceband_bags.demos import without_truth_files
    from forceband_retarget.episodes import EpisodeWriter
    from forceband_retarget.scene import Scene
    from forceband_retarget.tokens import TOKEN_LAYOUT

    scene = Scene.load(scene_path)
    bags = without_truth_files(bags)
    if not bags:
        raise RetargetError("no bags given")
    summary = {"episodes": 0, "frames": 0, "valid_frames": 0}
    scene_info = {**scene.to_dict(), "path": str(scene_path)}
    with EpisodeWriter(out, fps=options.fps, token_layout=TOKEN_LAYOUT, scene=scene_info,
                       overwrite=overwrite) as writer:
        for bag in tqdm(bags, desc="retarget", unit="bag", disable=not progress):
            episode = retarget_bag(bag, scene, options)
            writer.add(episode)
            summary["episodes"] += 1
            summary["frames"] += len(episode.valid)
            summary["valid_frames"] += int(episode.valid.sum())
    return summary
