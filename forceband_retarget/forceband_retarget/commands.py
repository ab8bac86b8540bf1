"""`forceband retarget` and `forceband episodes stats | render`: demonstration bags -> an episode set, and a look
at one. Heavy imports (OpenCV, PyAV, the bag reader) happen inside the handlers so `forceband --help` stays fast."""
import json
import pathlib
import sys

from forceband_driver.forceband_cli import non_negative_float, non_negative_int, positive_int

FORCE_BAR_MAX_N = 25.0
RENDER_SCALE = 4
STATS_OUT = "out/episodes_stats"


def _fail(command: str, error) -> int:
    print(f"forceband {command}: {error}", file=sys.stderr)
    return 2


def _user_errors():
    from forceband_bags.dataset import DatasetError
    from forceband_retarget.episodes import EpisodeSetError
    from forceband_retarget.keypoints import KeypointFileError
    from forceband_retarget.pipeline import RetargetError
    from forceband_retarget.scene import SceneError
    from forceband_retarget.tokens import TokenLayoutError
    from forceband_retarget.visual import MaskFileError

    return (RetargetError, SceneError, DatasetError, EpisodeSetError, TokenLayoutError, KeypointFileError,
            MaskFileError)


def _default_scene() -> pathlib.Path:
    from forceband_driver.ros_common import config_file

    return config_file("forceband_driver", "sim_scene")


def _retarget(args) -> int:
    try:
        from forceband_retarget.pipeline import RetargetOptions, retarget_bags

        options = RetargetOptions(fps=args.fps, force_source=args.force_source, hand=args.hand, mask_dir=args.masks,
                                  contact_gate_m=args.contact_gate_mm / 1000.0 if args.contact_gate_mm > 0 else None,
                                  contact_aperture_mm=args.contact_aperture_mm or None,
                                  vertical_approach_m=(args.vertical_approach_mm / 1000.0
                                                       if args.vertical_approach_mm > 0 else None),
                                  preshape_margin_mm=args.preshape_margin_mm if args.preshape_margin_mm > 0 else None)
        scene = args.scene or _default_scene()
        summary = retarget_bags(args.bags, args.out, scene, options, overwrite=args.overwrite,
                                progress=not args.quiet)
    except _user_errors() as error:
        return _fail("retarget", error)
    print(json.dumps(summary))
    print(f"wrote {args.out}: {summary['episodes']} episodes, {summary['frames']} frames at {args.fps} fps "
          f"({summary['valid_frames']} valid), scene {scene}, force from {args.force_source}")
    return 0


def episode_summary(episode_set) -> list:
    """Per episode: length, duration, valid share and the force and aperture ranges over its valid frames."""
    import numpy as np

    from forceband_retarget.episodes import POSE_NAMES
    from forceband_retarget.pipeline import true_grip_force

    aperture, force = POSE_NAMES.index("aperture"), POSE_NAMES.index("force_n")
    rows = []
    for index, episode in enumerate(episode_set.episodes):
        frames = episode_set.frames(index, images=False)
        valid = frames["valid"]
        state = frames["observation.state"][valid]

        def span(column):
            return [float(state[:, column].min()), float(state[:, column].max())] if len(state) else [None, None]

        row = {"episode_index": index, "object": episode.get("object"), "user": episode.get("user"),
               "frames": int(episode["length"]), "duration_s": round(episode["length"] / episode_set.fps, 2),
               "valid_fraction": round(float(valid.mean()), 3), "force_n": span(force),
               "aperture": span(aperture), "source_bag": episode.get("source_bag"),
               "force_source": episode.get("force_source")}
        truth = true_grip_force(episode.get("source_bag") or "", episode_set.fps)
        if truth is not None and len(truth) == len(valid):
            error = np.abs(frames["observation.state"][:, force] - truth)[valid & np.isfinite(truth)]
            row["force_abs_error_sum_n"], row["force_error_frames"] = float(error.sum()), int(len(error))
            row["force_mae_vs_truth_n"] = round(float(error.mean()), 3) if len(error) else None
        rows.append(row)
    return rows


def force_error_by_object(rows) -> dict:
    """MAE (N) of the episodes' f_t against the simulator's truth, pooled over the frames of each object."""
    by_object = {}
    for row in rows:
        if row.get("force_error_frames"):
            total, count = by_object.get(row["object"], (0.0, 0))
            by_object[row["object"]] = (total + row["force_abs_error_sum_n"], count + row["force_error_frames"])
    pooled = {name: round(total / count, 3) for name, (total, count) in sorted(by_object.items())}
    if by_object:
        pooled["all"] = round(sum(t for t, _ in by_object.values()) / sum(c for _, c in by_object.values()), 3)
    return pooled


def _stats_plot(episode_set, path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    from forceband_retarget.episodes import POSE_NAMES

    figure, (top, aperture_axis, force_axis) = plt.subplots(1, 3, figsize=(16, 5))
    colours = plt.cm.viridis(np.linspace(0, 1, max(len(episode_set), 2)))
    for index, episode in enumerate(episode_set.episodes):
        frames = episode_set.frames(index, images=False)
        state = np.where(frames["valid"][:, None], frames["observation.state"], np.nan)
        time_s = frames["timestamp"]
        label = f"{index}: {episode.get('object')}"
        top.plot(state[:, 0], state[:, 1], color=colours[index], label=label)
        aperture_axis.plot(time_s, state[:, POSE_NAMES.index("aperture")], color=colours[index])
        force_axis.plot(time_s, state[:, POSE_NAMES.index("force_n")], color=colours[index])
    top.set(title="gripper path (base frame, top view; invalid frames left out)", xlabel="x (m)", ylabel="y (m)",
            aspect="equal")
    aperture_axis.set(title="aperture g (1 = open)", xlabel="time (s)", ylim=(-0.05, 1.05))
    force_axis.set(title="grip force f = mean(thumb, index) (N)", xlabel="time (s)")
    if len(episode_set) <= 20:
        top.legend(fontsize=7)
    figure.tight_layout()
    figure.savefig(path, dpi=100)
    plt.close(figure)


def _stats(args) -> int:
    try:
        from forceband_retarget.episodes import EpisodeSet

        episode_set = EpisodeSet(args.episodes)
        rows = episode_summary(episode_set)
        out = pathlib.Path(args.out)
        out.mkdir(parents=True, exist_ok=True)
        totals = {"episodes": len(rows), "frames": sum(r["frames"] for r in rows),
                  "duration_s": round(sum(r["duration_s"] for r in rows), 2), "fps": episode_set.fps,
                  "objects": {name: sum(r["object"] == name for r in rows)
                              for name in sorted({r["object"] for r in rows})},
                  "valid_fraction": round(sum(r["valid_fraction"] * r["frames"] for r in rows)
                                          / max(sum(r["frames"] for r in rows), 1), 3)}
        force_error = force_error_by_object(rows)
        if force_error:
            totals["force_mae_vs_truth_n"] = force_error
        (out / "stats.json").write_text(json.dumps({"totals": totals, "episodes": rows}, indent=2) + "\n")
        _stats_plot(episode_set, out / "episodes.png")
    except _user_errors() as error:
        return _fail("episodes stats", error)

    def span(values):
        return "-" if values[0] is None else f"{values[0]:.2f}..{values[1]:.2f}"

    print("| episode | object | user | frames | duration (s) | valid | force (N) | aperture |")
    print("|---|---|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['episode_index']} | {r['object']} | {r['user']} | {r['frames']} | {r['duration_s']} | "
              f"{r['valid_fraction']:.0%} | {span(r['force_n'])} | {span(r['aperture'])} |")
    if "force_mae_vs_truth_n" in totals:
        print("f_t against the simulator's truth (<source_bag>.truth.npz), MAE (N) per object over valid frames:")
        print("| object | " + " | ".join(totals["force_mae_vs_truth_n"]) + " |")
        print("|---" * (len(totals["force_mae_vs_truth_n"]) + 1) + "|")
        print("| MAE (N) | " + " | ".join(f"{v:.3f}" for v in totals["force_mae_vs_truth_n"].values()) + " |")
    print(json.dumps(totals))
    print(f"written: {out}/stats.json, {out}/episodes.png")
    return 0


def render_frame(observation, tokens, state, valid, time_s, projection=None):
    """One frame for a person: the observation enlarged, the token entities' positions marked, the token rows as
    text and a force bar. Returns RGB uint8."""
    import cv2
    import numpy as np

    from forceband_retarget.episodes import POSE_NAMES
    from forceband_retarget.tokens import ENTITY_KINDS
    from forceband_retarget.visual import KEYPOINT_RGB

    height, width = observation.shape[:2]
    big = cv2.resize(observation, (width * RENDER_SCALE, height * RENDER_SCALE), interpolation=cv2.INTER_NEAREST)
    panel = np.full((big.shape[0], 360, 3), 24, np.uint8)
    if projection is not None:
        scaled = projection.scaled((big.shape[1], big.shape[0]))
        for row, colour in zip(tokens, ((255, 255, 255),) + KEYPOINT_RGB[:2]):
            point = scaled.project(row[3:6].astype(float))
            if np.isfinite(point).all():
                cv2.drawMarker(big, tuple(int(v) for v in point), colour, cv2.MARKER_CROSS, 14, 2)
    lines = [f"t = {time_s:5.2f} s   {'valid' if valid else 'INVALID'}"]
    for row in tokens:
        kind = ENTITY_KINDS[int(np.argmax(row[:3]))]
        lines.append(f"{kind:>6} p=({row[3]:+.2f},{row[4]:+.2f},{row[5]:+.2f})")
        lines.append(f"       rel=({row[12]:+.2f},{row[13]:+.2f},{row[14]:+.2f}) s={row[21]:+.2f} f={row[22]:.1f}")
    for number, text in enumerate(lines):
        cv2.putText(panel, text, (8, 22 + 20 * number), cv2.FONT_HERSHEY_SIMPLEX, 0.42,
                    (230, 230, 230) if valid or number else (255, 80, 80), 1, cv2.LINE_AA)
    force = float(state[POSE_NAMES.index("force_n")])
    aperture = float(state[POSE_NAMES.index("aperture")])
    bar_top, bar_bottom = 170, big.shape[0] - 30
    fill = np.clip(force / FORCE_BAR_MAX_N, 0, 1) if np.isfinite(force) else 0.0
    cv2.rectangle(panel, (20, bar_top), (60, bar_bottom), (90, 90, 90), 1)
    cv2.rectangle(panel, (21, int(bar_bottom - fill * (bar_bottom - bar_top))), (59, bar_bottom - 1), (230, 90, 40), -1)
    cv2.putText(panel, f"f {force:.1f} N", (12, bar_bottom + 20), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (230, 230, 230), 1,
                cv2.LINE_AA)
    cv2.putText(panel, f"g {aperture:.2f}", (90, bar_bottom + 20), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (230, 230, 230), 1,
                cv2.LINE_AA)
    cv2.putText(panel, f"0..{FORCE_BAR_MAX_N:.0f} N", (70, bar_top + 10), cv2.FONT_HERSHEY_SIMPLEX, 0.4,
                (160, 160, 160), 1, cv2.LINE_AA)
    return np.hstack([big, panel])


def _render(args) -> int:
    try:
        import av
        import numpy as np

        from forceband_retarget.episodes import IMAGE_KEY, EpisodeSet, EpisodeSetError
        from forceband_retarget.scene import Scene
        from forceband_retarget.visual import projection_of

        episode_set = EpisodeSet(args.episodes)
        frames = episode_set.frames(args.episode)
        projection = projection_of(Scene.from_dict(episode_set.scene, where=str(args.episodes))) \
            if episode_set.scene else None
        out = pathlib.Path(args.out)
        if out.suffix.lower() != ".mp4":
            raise EpisodeSetError(f"--out {out}: write an .mp4")
        out.parent.mkdir(parents=True, exist_ok=True)
        with av.open(str(out), mode="w") as container:
            stream = None
            for t in range(len(frames["valid"])):
                image = render_frame(frames[IMAGE_KEY][t], frames["observation.tokens"][t],
                                     frames["observation.state"][t], bool(frames["valid"][t]),
                                     float(frames["timestamp"][t]), projection)
                if stream is None:
                    stream = container.add_stream("libx264", rate=episode_set.fps, options={"crf": "20"})
                    stream.width, stream.height, stream.pix_fmt = image.shape[1], image.shape[0], "yuv420p"
                for packet in stream.encode(av.VideoFrame.from_ndarray(np.ascontiguousarray(image), format="rgb24")):
                    container.mux(packet)
            for packet in stream.encode():
                container.mux(packet)
    except _user_errors() as error:
        return _fail("episodes render", error)
    print(f"wrote {out}: episode {args.episode} ({len(frames['valid'])} frames at {episode_set.fps} fps)")
    return 0


def register(subparsers):
    from forceband_retarget.gripper import PRESHAPE_MARGIN_MM, VERTICAL_APPROACH_M
    from forceband_retarget.keypoints import HAND_NAMES
    from forceband_retarget.pipeline import CONTACT_APERTURE_MM, CONTACT_GATE_M, FORCE_SOURCES

    retarget = subparsers.add_parser(
        "retarget", help="demonstration bags -> an episode set (LeRobot v3 layout) for policy training",
        description="One episode per bag: the hand keypoints become the gripper's pose and aperture, EMG2Force's "
        "/forceband/finger_forces the grip force f = mean(thumb, index) at each frame's stamp (plus its 250 Hz "
        "window over the frame), the object poses the spatial-relation tokens, the video the embodiment-agnostic "
        "observation (arm masked and inpainted, a virtual 2F-85, object keypoints), sampled at --fps. The bags "
        "must be labelled (`forceband label IN OUT --model CKPT`). The set appears at --out only when every bag "
        "is done: a failure leaves nothing. Format: forceband_retarget/README.md.")
    retarget.add_argument("bags", nargs="+", help="labelled demonstration bag directories (.truth.npz files among "
                          "them are passed over, so demos/* works)")
    retarget.add_argument("--out", required=True, help="episode set to write (must not exist unless --overwrite)")
    retarget.add_argument("--scene", help="scene.yaml: camera intrinsics, T_scene_camera, T_base_scene, objects "
                          "(default: forceband_driver/config/sim_scene.yaml, the synthetic setup's)")
    retarget.add_argument("--fps", type=positive_int, default=10, help="episode frame rate (default 10)")
    retarget.add_argument("--force-source", choices=FORCE_SOURCES, default="estimate",
                          help="estimate (default): EMG2Force's labels in the bag. truth: the simulator's true "
                          "forces from <bag>.truth.npz, ONLY for the ablation 'policy trained on true forces'; "
                          "never for the method itself")
    retarget.add_argument("--contact-gate-mm", type=non_negative_float, default=CONTACT_GATE_M * 1000.0,
                          metavar="MM", help="f = 0 on frames whose pinch point is above the object's box or "
                          "farther than MM from it across or below: a grip force needs a touch, and the robot's "
                          f"fingertip sensors read 0 there (default {CONTACT_GATE_M * 1000.0:g}; 0 keeps every label)")
    retarget.add_argument("--contact-aperture-mm", type=non_negative_float, default=CONTACT_APERTURE_MM, metavar="MM",
                          help="with the contact gate, f = 0 also where the fingers are more than MM wider apart than "
                          "the object: a hand opened over it before the grasp or after the release is not touching it "
                          f"(default {CONTACT_APERTURE_MM:g}; 0: the pinch point alone decides)")
    retarget.add_argument("--vertical-approach-mm", type=non_negative_float, default=VERTICAL_APPROACH_M * 1000.0,
                          metavar="MM", help="the jaws come straight down onto the grasp point over its last MM, "
                          "blending in from the hand's path over the MM above that: fingertips converge on an "
                          "object from the side, parallel jaws must straddle it first (default "
                          f"{VERTICAL_APPROACH_M * 1000.0:g}; 0 keeps the hand's path)")
    retarget.add_argument("--preshape-margin-mm", type=non_negative_float, default=PRESHAPE_MARGIN_MM, metavar="MM",
                          help="coming down onto the grasp point the jaws open MM wider than the fingers (at most "
                          "the stroke; blended in over the vertical approach's heights): "
                          "rigid jaws need more clearance than a hand's pre-shape leaves (default "
                          f"{PRESHAPE_MARGIN_MM:g}; 0 keeps the hand's aperture)")
    retarget.add_argument("--hand", choices=HAND_NAMES, default="right", help="the demonstrating hand (default right)")
    retarget.add_argument("--masks", metavar="DIR", help="use SAM2 arm masks DIR/<bag name>.masks.npz (masks (F, H, "
                          "W) bool, stamps_ns (F,)) instead of masks from the hand keypoints")
    retarget.add_argument("--overwrite", action="store_true",
                          help="replace an existing --out (once the new set is whole)")
    retarget.add_argument("--quiet", action="store_true", help="no progress bar")
    retarget.set_defaults(func=_retarget)

    episodes = subparsers.add_parser("episodes", help="look at an episode set: stats | render",
                                     description="Inspect an episode set written by `forceband retarget`.")
    actions = episodes.add_subparsers(dest="episodes_command", metavar="<action>", required=True)
    stats = actions.add_parser(
        "stats", help="counts, durations, force and aperture ranges, and a PNG of every episode",
        description="Prints a table per episode and writes stats.json and episodes.png (gripper paths from above, "
        "aperture and force over time per episode) to --out; the episode set itself is never touched. Where a "
        "source bag has the simulator's <bag>.truth.npz beside it, also the MAE of the episodes' f_t against "
        "the true mean(thumb, index), per object.")
    stats.add_argument("episodes", help="episode set directory")
    stats.add_argument("--out", default=STATS_OUT, help=f"output directory (default {STATS_OUT})")
    stats.set_defaults(func=_stats)
    render = actions.add_parser(
        "render", help="an mp4 of one episode for a person: observation, token positions and text, force bar",
        description="Writes the episode's observation images enlarged, the token entities' positions projected "
        "with the set's scene camera, the token rows as text and the grip force as a bar.")
    render.add_argument("episodes", help="episode set directory")
    render.add_argument("--episode", type=non_negative_int, required=True, help="episode index")
    render.add_argument("--out", required=True, help="video to write (.mp4)")
    render.set_defaults(func=_render)
