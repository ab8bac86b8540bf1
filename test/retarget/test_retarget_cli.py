"""`forceband retarget` and `forceband episodes stats | render` end to end on a real synthetic demonstration bag
(`forceband simulate-demos`), labelled by `forceband label` with a ridge EMG2Force baseline fitted on a tiny
simulated dataset."""
import json
import pathlib
import shutil

import numpy as np
import pytest
import yaml

from forceband_driver.forceband_cli import main
from forceband_driver.objects import OBJECTS
from forceband_driver.schema import FINGERS
from forceband_retarget.episodes import IMAGE_KEY, EpisodeSet
from forceband_retarget.gripper import ApertureCalibration

SIM_SCENE = pathlib.Path(__file__).resolve().parents[2] / "forceband_driver" / "config" / "sim_scene.yaml"
LABEL_FIRST = "label it first: forceband label IN OUT --model CKPT"


@pytest.fixture(scope="module")
def bags(tmp_path_factory):
    root = tmp_path_factory.mktemp("retarget_cli")
    assert main(["simulate-demos", "--objects", "ketchup", "--demos-per-object", "1", "--out", str(root / "demos"),
                 "--seed", "1", "--quiet"]) == 0
    assert main(["simulate-dataset", "--users", "1", "--minutes", "0.15", "--calibration-minutes", "0", "--out",
                 str(root / "dataset"), "--seed", "0", "--quiet"]) == 0
    assert main(["train", "--data", str(root / "dataset"), "--out", str(root / "ridge.pt"), "--baseline"]) == 0
    (root / "labelled").mkdir()
    assert main(["label", str(root / "demos" / "ketchup_00"), str(root / "labelled" / "ketchup_00"), "--model",
                 str(root / "ridge.pt"), "--quiet"]) == 0
    return {"root": root, "labelled": root / "labelled" / "ketchup_00", "unlabelled": root / "demos" / "ketchup_00"}


@pytest.fixture(scope="module")
def episodes(bags):
    out = bags["root"] / "episodes"
    assert main(["retarget", str(bags["labelled"]), "--out", str(out), "--quiet"]) == 0
    return out


def _truth(bag):
    with np.load(pathlib.Path(f"{bag}.truth.npz")) as truth:
        return {key: truth[key] for key in truth.files}


def test_retarget_writes_one_episode_aligned_with_the_bag(bags, episodes):
    episode_set = EpisodeSet(episodes)
    assert len(episode_set) == 1 and episode_set.fps == 10
    meta = episode_set.episodes[0]
    assert meta["object"] == "ketchup" and meta["user"] == "user03"
    assert meta["source_bag"] == str(bags["labelled"]) and meta["force_source"] == "estimate"
    assert meta["tasks"] == ["pick, squeeze and place the ketchup"]
    frames = episode_set.frames(0)
    truth = _truth(bags["labelled"])
    length = len(frames["valid"])
    camera_s = (truth["frame_time_ns"][-1] - truth["frame_time_ns"][0]) / 1e9
    assert abs(length - (camera_s * 10 + 1)) <= 1
    assert frames[IMAGE_KEY].shape == (length, 96, 128, 3)
    valid = frames["valid"]
    assert valid.mean() > 0.8

    # the frames are the camera frames nearest a 10 fps grid: the gripper sits at the true pinch point of the
    # frame with the same stamp, and the object token at the object's true pose (tracker noise: centimetres)
    stamps = truth["frame_time_ns"][0] + np.round(np.arange(length) * 1e8).astype(np.int64)
    rows = np.abs(truth["frame_time_ns"][None, :] - stamps[:, None]).argmin(axis=1)
    tips = truth["keypoints_scene_m"][rows]
    pinch = 0.5 * (tips[:, 4] + tips[:, 8])
    state = frames["observation.state"]
    position_error = np.linalg.norm(state[valid, :3] - pinch[valid], axis=1)
    assert np.percentile(position_error, 95) < 0.02
    object_error = np.linalg.norm(frames["observation.tokens"][valid, 1, 3:6]
                                  - truth["object_pose_scene"][rows][valid, :3, 3], axis=1)
    assert np.percentile(object_error, 95) < 0.03

    # f_t: EMG2Force's mean(thumb, index) at the frame's stamp where the pads can touch the object, 0 where the
    # hand is clearly away from it (the contact gate); its window ends there; actions are the next state
    expected = _label_at(bags["labelled"], stamps)
    held = np.interp(truth["frame_time_ns"][rows], truth["force_time_ns"],
                     truth["finger_force_n"][:, [FINGERS.index("thumb"), FINGERS.index("index")]].mean(axis=1)) > 0.5
    assert held[valid].sum() > 10 and np.allclose(state[valid & held, 10], expected[valid & held], atol=1e-4)
    object_position = truth["object_pose_scene"][rows][:, :3, 3]
    away = ((np.linalg.norm(pinch[:, :2] - object_position[:, :2], axis=1) > 0.08)
            | (pinch[:, 2] > object_position[:, 2] + 0.14 + 0.03))
    assert (valid & away).sum() > 10 and np.all(state[valid & away, 10] == 0.0)
    # ...and gated where the hand is over the object but opened wider than it (before the grasp, after the release)
    finger_gap_mm = 1000.0 * (np.linalg.norm(tips[:, 4] - tips[:, 8], axis=1) - ApertureCalibration().closed_distance_m)
    opened = ~away & ~held & (finger_gap_mm > OBJECTS["ketchup"].contact_width_mm + 12.0)
    assert (valid & opened).sum() >= 3 and meta["force_gated_frames"] >= (valid & (away | opened)).sum()
    assert meta["contact_gate_m"] == 0.02 and meta["contact_aperture_mm"] == 6.0
    assert np.allclose(frames["observation.force_window"][valid, -1], state[valid, 10])
    assert np.allclose(frames["action"][:-1][valid[1:] & valid[:-1]], state[1:][valid[1:] & valid[:-1]])
    assert np.allclose(frames["observation.tokens"][valid, 0, 22], state[valid, 10])
    assert np.allclose(frames["observation.tokens"][valid, 0, 21], state[valid, 9])


def _label_at(bag, stamps):
    """EMG2Force's mean(thumb, index) in the labelled bag at the camera frames nearest `stamps`."""
    from forceband_bags.demos import read_demo

    recording = read_demo(bag)
    labels = recording.finger_forces
    grip = labels.force[:, [FINGERS.index("thumb"), FINGERS.index("index")]].mean(axis=1)
    frame_stamps = recording.frames.stamps_ns
    chosen = frame_stamps[np.abs(frame_stamps[None, :] - stamps[:, None]).argmin(axis=1)]
    return np.interp(chosen - labels.stamps_ns[0], labels.stamps_ns - labels.stamps_ns[0], grip)


def test_without_the_contact_gate_every_frame_keeps_its_label(bags):
    out = bags["root"] / "episodes_ungated"
    assert main(["retarget", str(bags["labelled"]), "--out", str(out), "--contact-gate-mm", "0", "--quiet"]) == 0
    episode_set = EpisodeSet(out)
    frames = episode_set.frames(0, images=False)
    assert episode_set.episodes[0]["contact_gate_m"] == 0.0 and episode_set.episodes[0]["force_gated_frames"] == 0
    start = episode_set.episodes[0]["start_ns"]
    stamps = start + np.round(np.arange(len(frames["valid"])) * 1e8).astype(np.int64)
    valid = frames["valid"]
    assert np.allclose(frames["observation.state"][valid, 10], _label_at(bags["labelled"], stamps)[valid], atol=1e-4)


def test_an_unlabelled_bag_is_refused_and_nothing_is_written(bags, capsys):
    out = bags["root"] / "refused"
    assert main(["retarget", str(bags["labelled"]), str(bags["unlabelled"]), "--out", str(out), "--quiet"]) == 2
    error = capsys.readouterr().err
    assert LABEL_FIRST in error and str(bags["unlabelled"]) in error
    assert not out.exists()
    assert not [p for p in bags["root"].iterdir() if p.name.startswith(".refused")]


def test_true_forces_for_the_ablation(bags, episodes):
    """Given as `demos/*` names them, the bag and its truth file: the truth file is passed over."""
    out = bags["root"] / "episodes_truth"
    assert main(["retarget", str(bags["labelled"]), f"{bags['labelled']}.truth.npz", "--out", str(out),
                 "--force-source", "truth", "--quiet"]) == 0
    assert len(EpisodeSet(out)) == 1
    frames = EpisodeSet(out).frames(0, images=False)
    truth = _truth(bags["labelled"])
    grip = truth["finger_force_n"][:, [FINGERS.index("thumb"), FINGERS.index("index")]].mean(axis=1)
    assert EpisodeSet(out).episodes[0]["force_source"] == "truth"
    valid = frames["valid"]
    estimate = EpisodeSet(episodes).frames(0, images=False)["observation.state"][:, 10]
    assert grip.max() > 3.0 and frames["observation.state"][valid, 10].max() > 3.0
    assert not np.allclose(frames["observation.state"][valid, 10], estimate[valid])
    # `episodes stats` scores f_t against the truth file beside the source bag: zero for the truth itself
    assert main(["episodes", "stats", str(out), "--out", str(bags["root"] / "stats_truth")]) == 0
    assert main(["episodes", "stats", str(episodes), "--out", str(bags["root"] / "stats_estimate")]) == 0
    truth_error = json.loads((bags["root"] / "stats_truth" / "stats.json").read_text())["totals"]
    estimate_error = json.loads((bags["root"] / "stats_estimate" / "stats.json").read_text())["totals"]
    assert truth_error["force_mae_vs_truth_n"]["ketchup"] < 1e-3
    assert estimate_error["force_mae_vs_truth_n"]["ketchup"] > 0.05


def test_bad_input_is_refused_naming_the_file(bags, tmp_path, capsys):
    scene = yaml.safe_load(SIM_SCENE.read_text())
    no_intrinsics = tmp_path / "no_intrinsics.yaml"
    no_intrinsics.write_text(yaml.safe_dump({k: v for k, v in scene.items() if k != "camera"}))
    assert main(["retarget", str(bags["labelled"]), "--out", str(tmp_path / "a"), "--scene", str(no_intrinsics),
                 "--quiet"]) == 2
    assert "no_intrinsics.yaml" in capsys.readouterr().err

    no_ketchup = tmp_path / "no_ketchup.yaml"
    no_ketchup.write_text(yaml.safe_dump({**scene, "objects": [o for o in scene["objects"] if o != "ketchup"]}))
    assert main(["retarget", str(bags["labelled"]), "--out", str(tmp_path / "b"), "--scene", str(no_ketchup),
                 "--quiet"]) == 2
    error = capsys.readouterr().err
    assert "'ketchup'" in error and str(bags["labelled"]) in error

    shifted = tmp_path / "shifted" / "ketchup_00"
    shutil.copytree(bags["labelled"], shifted)
    truth = _truth(bags["labelled"])
    truth["force_time_ns"] = truth["force_time_ns"] + 1000 * 10**9
    np.savez(f"{shifted}.truth.npz", **truth)
    assert main(["retarget", str(shifted), "--out", str(tmp_path / "c"), "--force-source", "truth", "--quiet"]) == 2
    error = capsys.readouterr().err
    assert "do not overlap" in error and str(shifted) in error
    assert sorted(p.name for p in tmp_path.iterdir()) == ["no_intrinsics.yaml", "no_ketchup.yaml", "shifted"]


def test_sam2_mask_files_replace_the_keypoint_masks(bags, episodes, tmp_path, capsys):
    from forceband_bags.demos import read_demo
    from forceband_driver.scene_render import SKIN_RGB

    frames = read_demo(bags["labelled"]).frames
    first = frames.decode(0)
    masks = np.zeros((len(frames), *first.shape[:2]), bool)      # masks that remove nothing: the arm stays
    np.savez(tmp_path / "ketchup_00.masks.npz", masks=masks, stamps_ns=frames.stamps_ns)
    out = tmp_path / "episodes_sam2"
    assert main(["retarget", str(bags["labelled"]), "--out", str(out), "--masks", str(tmp_path), "--quiet"]) == 0
    kept = EpisodeSet(out).frames(0)[IMAGE_KEY].astype(int)
    masked = EpisodeSet(episodes).frames(0)[IMAGE_KEY].astype(int)
    skin_pixels = [(np.abs(images - SKIN_RGB).max(axis=-1) < 25).sum() for images in (kept, masked)]
    assert skin_pixels[0] > 10 * max(skin_pixels[1], 1)
    assert main(["retarget", str(bags["labelled"]), "--out", str(tmp_path / "x"), "--masks", str(tmp_path / "none"),
                 "--quiet"]) == 2
    assert "ketchup_00.masks.npz: no such mask file" in capsys.readouterr().err


def test_episodes_stats_and_render(episodes, tmp_path, capsys):
    before = sorted(str(p) for p in episodes.rglob("*"))
    assert main(["episodes", "stats", str(episodes), "--out", str(tmp_path / "stats")]) == 0
    printed = capsys.readouterr().out
    assert "| 0 | ketchup | user03 |" in printed
    stats = json.loads((tmp_path / "stats" / "stats.json").read_text())
    assert stats["totals"]["episodes"] == 1 and stats["totals"]["objects"] == {"ketchup": 1}
    low, high = stats["episodes"][0]["aperture"]
    assert 0.0 <= low < high <= 1.0
    assert (tmp_path / "stats" / "episodes.png").stat().st_size > 10_000
    assert sorted(str(p) for p in episodes.rglob("*")) == before

    import av

    video = tmp_path / "episode0.mp4"
    assert main(["episodes", "render", str(episodes), "--episode", "0", "--out", str(video)]) == 0
    with av.open(str(video)) as container:
        decoded = [frame.to_ndarray(format="rgb24") for frame in container.decode(video=0)]
    assert len(decoded) == EpisodeSet(episodes).episodes[0]["length"]
    assert decoded[0].shape[0] == 96 * 4
    assert main(["episodes", "render", str(episodes), "--episode", "5", "--out", str(video)]) == 2
    assert "no episode 5" in capsys.readouterr().err


def _last_approach(frames):
    """(planar distance to the grasp point, height above it) of the valid frames before the grasp, the grasp
    being the lowest valid frame before the object leaves the table."""
    state, valid = frames["observation.state"], frames["valid"]
    object_z = frames["observation.tokens"][:, 1, 5]
    lifted = np.flatnonzero(valid & (object_z > object_z[valid][0] + 0.01))[0]
    before = np.flatnonzero(valid[:lifted])
    grasp = before[np.argmin(state[before, 2])]
    approach = before[before < grasp]
    return np.linalg.norm(state[approach, :2] - state[grasp, :2], axis=1), state[approach, 2] - state[grasp, 2]


def test_the_jaws_come_straight_down_onto_the_grasp_unless_asked_not_to(bags, episodes):
    straight = EpisodeSet(episodes)
    distance, height = _last_approach(straight.frames(0, images=False))
    low = height <= 0.03
    assert low.sum() >= 2 and distance[low].max() < 1e-6
    assert straight.episodes[0]["vertical_approach_m"] == 0.03 and straight.episodes[0]["approach_shift_max_mm"] > 1.0
    out = bags["root"] / "episodes_hand_path"
    assert main(["retarget", str(bags["labelled"]), "--out", str(out), "--vertical-approach-mm", "0", "--quiet"]) == 0
    hand_path = EpisodeSet(out)
    distance, height = _last_approach(hand_path.frames(0, images=False))
    assert distance[height <= 0.03].max() > 0.002, "the demonstrator's fingertips converge on the object sideways"
    assert hand_path.episodes[0]["vertical_approach_m"] == 0.0 and hand_path.episodes[0]["approach_shift_max_mm"] == 0.0


def test_the_jaws_open_wider_near_the_grasp_unless_asked_not_to(bags, episodes):
    from forceband_driver.schema import GRIPPER_STROKE_MM

    wide = EpisodeSet(episodes)
    out = bags["root"] / "episodes_hand_aperture"
    assert main(["retarget", str(bags["labelled"]), "--out", str(out), "--preshape-margin-mm", "0", "--quiet"]) == 0
    hand = EpisodeSet(out)
    assert wide.episodes[0]["preshape_margin_mm"] == 20.0 and hand.episodes[0]["preshape_margin_mm"] == 0.0
    wide_state, hand_state = (s.frames(0, images=False)["observation.state"] for s in (wide, hand))
    valid = hand.frames(0, images=False)["valid"]
    added_mm = np.where(valid, wide_state[:, 9] - hand_state[:, 9], 0.0) * GRIPPER_STROKE_MM
    assert added_mm.max() == pytest.approx(20.0, abs=0.5) and added_mm.min() > -1e-3
    np.testing.assert_allclose(wide_state[:, :9], hand_state[:, :9])                   # the same path
    widest = int(np.argmax(added_mm))
    high = valid & (hand_state[:, 2] > hand_state[widest, 2] + 0.06)
    assert high[:widest].any() and np.abs(added_mm[high]).max() < 1e-3                 # the reach starts as the hand
