"""Table-2 evaluation in the simulated world: pick-and-place and squeeze successes per object and controller.

Rows: the scripted plans (plans.py, "oracle": they read the layout from the tracker, never learned) and learned
policies (`policy_driver.PolicyDriver`: a checkpoint closed-loop on the world's camera view and tokens). Every
row faces the same trials: trial i of an object draws its layout (forceband_driver.task.draw_placement), friction,
stiffness and tracker bias from one seed, from a random stream of its own (EVAL_SEED_STREAM) that the synthetic
demonstrations never use, so a learned policy is evaluated on layouts it was not trained on.

Executors (what turns the action into gripper commands, at CONTROL_RATE_HZ):
* binary     - g < 0.05 (a close command) closes the gripper fully with the minimum force setting (20 N,
               FOR = 0), else it opens to g.
* continuous - the gripper is position-controlled to g * stroke with CONTINUOUS_FORCE_LIMIT_N.
* force      - the ForceController (pre-grasp pause, then PD force tracking of f).
Policy time stops while the force controller pauses the policy; the world keeps running.

Stages (for the squeeze rule; the same for every row, read off the world, not off the policy): pick until the
object is first lifted LIFTED_HEIGHT_M, squeeze until it has been carried TRANSPORT_START_M sideways from where
it was picked, place after that.

Success rules (exact)
---------------------
pick-and-place: the grasp was not missed, the object was lifted at least 5 cm, it never left the grasp above
    1 cm (no drop), and after release it stands on the table within 3 cm of the target.
squeeze (objects with a demonstrated squeeze force; chips are N/A as in Table 2): the rollout is a
    pick-and-place success (a squeeze of a dropped object does not count), it was never crushed (grip force
    above its crush_force_n), the peak of the measured grip force during the squeeze stage (50 ms moving
    average) lies within SQUEEZE_BAND_FRACTION (25 %) of the object's demonstrated squeeze force, and it
    exceeds the hold force (median over the last 0.5 s of the pick stage) by at least max(3 N, 30 % of the
    hold force).
"""
import json
import math
import pathlib
import time
from dataclasses import asdict, dataclass, field

import numpy as np

from forceband_driver.objects import OBJECTS
from forceband_driver.task import draw_placement
from forceband_retarget.rotations import from_r6d
from forceband_ur5.controller import CLOSE_THRESHOLD, ControllerConfig, ControllerInput, ForceController
from forceband_ur5.plans import PLAN_KINDS, STAGES, EndEffectorAction, ScriptedPlan
from forceband_ur5.world.gripper import FORCE_RANGE_N, SPEED_RANGE_MM_S, STROKE_MM, GripperCommand
from forceband_ur5.world.scene import LIFTED_HEIGHT_M, SLIPPED, PickPlaceWorld, TrialConditions

CONTROL_RATE_HZ = 100.0
WORLD_SUBSTEPS = 2
BINARY_CLOSE_SPEED_MM_S = 100.0
CONTINUOUS_FORCE_LIMIT_N = 100.0
SQUEEZE_BAND_FRACTION = 0.25
HOLD_MARGIN_N = 3.0
HOLD_MARGIN_FRACTION = 0.3
HOLD_WINDOW_S = 0.5
PEAK_SMOOTHING_S = 0.05
SETTLE_AFTER_S = 1.0
"""Simulated time after the plan ends, for the released object to come to rest."""
MAX_PAUSED_S = 10.0
"""World time a trial may spend with the policy paused (a pre-grasp that never settles) before it is cut off."""
TRANSPORT_START_M = 0.02
FAILURE_COUNTS = ("missed", "dropped", "dropped_slipped", "crushed")
"""Per-object failure tallies that a row's total sums as well (the tables show missed / dropped (slipped))."""
EVAL_SEED_STREAM = 0x5E7A1
"""The first word of every evaluation trial's seed sequence: simulate-demos seeds its layouts otherwise."""


@dataclass
class TrialResult:
    object_name: str
    controller: str
    seed: int
    pick_place_success: bool
    squeeze_success: object
    """True/False, or None where squeezing is not required (chips)."""
    missed: bool
    dropped: bool
    crushed: bool
    hold_force_n: float
    squeeze_peak_n: float
    demonstrated_squeeze_n: object
    placement: dict = field(default_factory=dict)
    miss_reason: str = ""
    drop_cause: str = ""
    """How a dropped object left the grasp: world.scene.SLIPPED (the grip could not carry it) or LET_GO."""
    non_finite_actions: int = 0
    """Actions the driver produced that were not finite (held as the last finite one, never executed)."""
    policy_errors: list = field(default_factory=list)
    """PolicyError messages of a learned row (the last safe action was held each time)."""
    chunks: int = 0
    trace: dict = field(default_factory=dict, repr=False)


def squeeze_verdict(obj, hold_force_n, squeeze_peak_n, pick_place_success, crushed):
    """The squeeze rule of the module docstring; None for objects with no demonstrated squeeze."""
    if obj.squeeze_force_n is None:
        return None
    in_band = abs(squeeze_peak_n - obj.squeeze_force_n) <= SQUEEZE_BAND_FRACTION * obj.squeeze_force_n
    above_hold = squeeze_peak_n - hold_force_n >= max(HOLD_MARGIN_N, HOLD_MARGIN_FRACTION * hold_force_n)
    return bool(pick_place_success and not crushed and in_band and above_hold)


def trial_seed(seed: int, object_name: str, trial: int) -> int:
    return seed * 1_000_003 + list(OBJECTS).index(object_name) * 1_000 + trial


def make_world(object_name: str, seed: int) -> PickPlaceWorld:
    """The trial's world: layout, friction, stiffness and tracker bias from the evaluation stream of `seed`."""
    rng = np.random.default_rng([EVAL_SEED_STREAM, seed])
    placement = draw_placement(rng)
    return PickPlaceWorld(OBJECTS[object_name], TrialConditions.draw(rng), rng, placement)


class PlanDriver:
    """A scripted plan as a driver: it reads the tracker's object pose once, at the start of the trial."""

    def __init__(self, kind: str, world: PickPlaceWorld):
        reported = world.reported_object_pose()
        yaw = float(np.arctan2(reported[1, 0], reported[0, 0]))
        self.plan = ScriptedPlan(kind, world.obj, world.rng, object_xy=reported[:2, 3], object_yaw=yaw,
                                 target_xy=world.target_xy, start_position_m=world.tcp.position)
        self.duration_s = self.plan.duration_s

    def action(self, tau: float, world: PickPlaceWorld) -> EndEffectorAction:
        return self.plan.action(tau)[0]


def _rotation_of(action: EndEffectorAction):
    """The action's rotation matrix, or None when any of its numbers is not finite or r6D is degenerate."""
    values = (*action.position_m, *action.rotation_6d, action.aperture, action.force_n)
    if not all(math.isfinite(v) for v in values):
        return None
    try:
        return from_r6d(action.rotation_6d)
    except ValueError:
        return None


def _gripper_command(kind, controller, action, world, now):
    if kind == "binary":
        if action.aperture < CLOSE_THRESHOLD:
            return GripperCommand(0.0, BINARY_CLOSE_SPEED_MM_S, FORCE_RANGE_N[0]), False
        return GripperCommand(action.aperture * STROKE_MM, SPEED_RANGE_MM_S[1], FORCE_RANGE_N[0]), False
    if kind == "continuous":
        return GripperCommand(action.aperture * STROKE_MM, SPEED_RANGE_MM_S[1], CONTINUOUS_FORCE_LIMIT_N), False
    out = controller.update(ControllerInput(
        time_s=now, aperture_command=action.aperture, target_force_n=action.force_n,
        measured_force_n=world.measured_grip_force(), force_stamp_s=now, aperture_mm=world.gripper.aperture_mm))
    return out.command, out.policy_paused


class StageTracker:
    """pick -> squeeze -> place from what the world does (module docstring)."""

    def __init__(self):
        self.stage = 0
        self._picked_xy = None

    def update(self, world: PickPlaceWorld) -> int:
        if self.stage == 0 and world.engaged and world.object_z >= LIFTED_HEIGHT_M:
            self.stage = 1
            self._picked_xy = world.object_xy.copy()
        elif self.stage == 1 and float(np.linalg.norm(world.object_xy - self._picked_xy)) > TRANSPORT_START_M:
            self.stage = 2
        return self.stage


def rollout(world: PickPlaceWorld, driver, kind: str, label: str, seed: int,
            config: ControllerConfig = ControllerConfig(), keep_trace: bool = True, on_step=None) -> TrialResult:
    """Closed loop at CONTROL_RATE_HZ: the driver's action -> the `kind` executor -> the world. A non-finite
    action is never executed: the last finite one is held (open and in place before any). `on_step(world,
    action, tau)` sees every control step (rollout video)."""
    obj = world.obj
    controller = ForceController(config) if kind == "force" else None
    dt = 1.0 / CONTROL_RATE_HZ
    tau = 0.0
    paused_s = 0.0
    stages = StageTracker()
    held = EndEffectorAction(tuple(world.tcp.position), tuple(world.tcp.rotation_6d), 1.0, 0.0)
    held_rotation = world.tcp.rotation.copy()
    non_finite = 0
    times, forces, targets, stage_trace, apertures = [], [], [], [], []
    while tau < driver.duration_s + SETTLE_AFTER_S and paused_s < MAX_PAUSED_S:
        action = driver.action(tau, world)
        if action is not held:
            rotation = _rotation_of(action)
            if rotation is None:
                non_finite += 1
            else:
                held, held_rotation = action, rotation
        command, paused = _gripper_command(kind, controller, held, world, world.time_s)
        world.gripper.command(command)
        if paused:
            paused_s += dt
        else:
            world.tcp.target = np.array(held.position_m, dtype=float)
            world.tcp.target_rotation = held_rotation
            tau += dt
        for _ in range(WORLD_SUBSTEPS):
            world.step(dt / WORLD_SUBSTEPS)
        if on_step is not None:
            on_step(world, held, tau)
        times.append(world.time_s)
        forces.append(world.measured_grip_force())
        targets.append(held.force_n)
        stage_trace.append(stages.update(world))
        apertures.append(world.gripper.aperture_mm)
    force = np.asarray(forces)
    stage_index = np.asarray(stage_trace)
    window = max(int(PEAK_SMOOTHING_S * CONTROL_RATE_HZ), 1)
    smoothed = np.convolve(force, np.ones(window) / window, mode="same")
    pick = np.flatnonzero(stage_index == 0)
    hold = float(np.median(force[pick[-int(HOLD_WINDOW_S * CONTROL_RATE_HZ):]])) if pick.size else 0.0
    squeeze = stage_index == 1
    peak = float(smoothed[squeeze].max()) if squeeze.any() else 0.0
    trace = {"time_s": times, "force_n": forces, "target_n": targets, "stage": stage_trace,
             "aperture_mm": apertures} if keep_trace else {}
    placement = world.placement
    return TrialResult(
        object_name=obj.name, controller=label, seed=seed,
        pick_place_success=bool(world.placed_on_target), missed=world.missed, dropped=world.dropped,
        squeeze_success=squeeze_verdict(obj, hold, peak, world.placed_on_target, world.crushed),
        crushed=world.crushed, hold_force_n=hold, squeeze_peak_n=peak,
        demonstrated_squeeze_n=obj.squeeze_force_n,
        placement={"object_xy": list(placement.object_xy), "object_yaw": placement.object_yaw,
                   "target_xy": list(placement.target_xy)},
        miss_reason=world.miss_reason, drop_cause=world.release_cause if world.dropped else "",
        non_finite_actions=non_finite, trace=trace)


def run_trial(object_name: str, kind: str, seed: int, config: ControllerConfig = ControllerConfig(),
              keep_trace: bool = True, plan_kind: str = None) -> TrialResult:
    """One scripted rollout: `kind` is the gripper executor, `plan_kind` the plan driving it (default: the
    executor's own plan)."""
    world = make_world(object_name, seed)
    return rollout(world, PlanDriver(plan_kind or kind, world), kind, kind, seed, config, keep_trace)


@dataclass(frozen=True)
class Row:
    """One row of the table: a label, the gripper executor, and what drives it (a plan kind or a checkpoint)."""
    label: str
    executor: str
    plan: str = None
    checkpoint: str = None
    temporal_ensemble_coeff: float = None
    """A learned row's chunk execution (forceband_policy.runtime.ChunkExecutor; None: the newest chunk alone)."""
    noise_scale: float = None
    """A learned row's flow noise scale (forceband_policy.runtime.PolicyRunner; None: its default)."""


def run_row_trial(row: Row, object_name: str, seed: int, config: ControllerConfig, keep_trace: bool,
                  video_path=None) -> TrialResult:
    world = make_world(object_name, seed)
    if row.checkpoint is None:
        return rollout(world, PlanDriver(row.plan, world), row.executor, row.label, seed, config, keep_trace)
    from forceband_ur5.policy_driver import PolicyDriver

    driver = PolicyDriver(row.checkpoint, world, seed=seed, video_path=video_path,
                          temporal_ensemble_coeff=row.temporal_ensemble_coeff, noise_scale=row.noise_scale)
    try:
        result = rollout(world, driver, row.executor, row.label, seed, config, keep_trace, on_step=driver.on_step)
    finally:
        driver.close()
    result.policy_errors = driver.policy_errors
    result.chunks = driver.chunks
    return result


def evaluate(rows, objects, trials: int, seed: int = 0, config: ControllerConfig = ControllerConfig(),
             progress=None, video_dir: pathlib.Path = None):
    """Runs trials x objects x rows; trial i of an object uses the same seed for every row, so all rows face
    the same layouts, friction and stiffness. Learned rows film their first trial per object into video_dir."""
    results = []
    for row in rows:
        for name in objects:
            for trial in range(trials):
                video = None
                if video_dir is not None and row.checkpoint is not None and trial == 0:
                    video = pathlib.Path(video_dir) / f"{row.label}_{name}.mp4"
                results.append(run_row_trial(row, name, trial_seed(seed, name, trial), config, trial == 0, video))
                if progress is not None:
                    progress.update(1)
    return results


def summarize(results, objects, labels):
    table = {}
    for label in labels:
        row = {}
        for name in objects:
            mine = [r for r in results if r.controller == label and r.object_name == name]
            squeeze = [r.squeeze_success for r in mine]
            row[name] = {
                "trials": len(mine),
                "pick_place": sum(r.pick_place_success for r in mine),
                "squeeze": None if any(s is None for s in squeeze) else sum(squeeze),
                "missed": sum(r.missed for r in mine), "dropped": sum(r.dropped for r in mine),
                "dropped_slipped": sum(r.drop_cause == SLIPPED for r in mine),
                "crushed": sum(r.crushed for r in mine),
                "non_finite_actions": sum(r.non_finite_actions for r in mine),
                "median_hold_n": float(np.median([r.hold_force_n for r in mine])),
                "median_squeeze_peak_n": float(np.median([r.squeeze_peak_n for r in mine])),
            }
        row["total"] = {"trials": sum(c["trials"] for c in row.values()),
                        "pick_place": sum(c["pick_place"] for c in row.values()),
                        "squeeze": sum(c["squeeze"] or 0 for c in row.values()),
                        "squeeze_trials": sum(c["trials"] for c in row.values() if c["squeeze"] is not None),
                        **{key: sum(c[key] for c in row.values()) for key in FAILURE_COUNTS}}
        table[label] = row
    return table


def _cell(cell) -> str:
    squeeze = "N/A" if cell["squeeze"] is None else str(cell["squeeze"])
    return f"{cell['pick_place']}-{squeeze}"


def _total(row) -> str:
    total = row["total"]
    return f"{total['pick_place']}/{total['trials']} - {total['squeeze']}/{total['squeeze_trials']}"


def _failures(row) -> str:
    total = row["total"]
    return f"{total['missed']} / {total['dropped']} ({total['dropped_slipped']})"


def table_text(table, objects) -> str:
    """The Table-2 layout: 'pick-and-place - squeeze' successes per object, and the totals."""
    width = max(11, *(len(n) + 1 for n in objects))
    label_width = max(12, *(len(label) + 2 for label in table))
    lines = ["Object".ljust(label_width) + "".join(n.rjust(width) for n in objects) + "total".rjust(14)
             + "missed / dropped (slipped)".rjust(28),
             "Weight (g)".ljust(label_width) + "".join(f"{OBJECTS[n].weight_g:g}".rjust(width) for n in objects),
             "Width (mm)".ljust(label_width) + "".join(
                 f"{OBJECTS[n].width_at_20n_mm:g}~{OBJECTS[n].contact_width_mm:g}".rjust(width) for n in objects)]
    for label, row in table.items():
        lines.append(label.ljust(label_width) + "".join(_cell(row[name]).rjust(width) for name in objects)
                     + _total(row).rjust(14) + _failures(row).rjust(28))
    trials = next(iter(next(iter(table.values())).values()))["trials"]
    lines.append(f"(pick-and-place - squeeze successes out of {trials} trials; oracle = scripted plan)")
    return "\n".join(lines)


def table_markdown(table, objects) -> str:
    """The same table as GitHub markdown (README, table2.md)."""
    lines = ["| | " + " | ".join(name.replace("_", " ") for name in objects)
             + " | total | missed / dropped (slipped) |",
             "|---|" + "---|" * (len(objects) + 2)]
    for label, row in table.items():
        lines.append(f"| {label} | " + " | ".join(_cell(row[name]) for name in objects)
                     + f" | {_total(row)} | {_failures(row)} |")
    return "\n".join(lines)


def plot_traces(results, objects, labels, path: pathlib.Path) -> None:
    """One panel per (row, object): the first trial's measured force and the commanded f, on pick / squeeze /
    place shading."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    colours = {"pick": "#dbe9f6", "squeeze": "#fde2c8", "place": "#dcefd8"}
    figure, axes = plt.subplots(len(labels), len(objects), figsize=(2.6 * len(objects), 2.2 * len(labels)),
                                squeeze=False, sharey=True)
    for row, label in enumerate(labels):
        for column, name in enumerate(objects):
            axis = axes[row][column]
            trial = next(r for r in results if r.controller == label and r.object_name == name and r.trace)
            t = np.asarray(trial.trace["time_s"])
            stage = np.asarray(trial.trace["stage"])
            for index, stage_name in enumerate(STAGES):
                mask = stage == index
                if mask.any():
                    axis.axvspan(t[mask][0], t[mask][-1], color=colours[stage_name], lw=0,
                                 label=stage_name if row == column == 0 else None)
            axis.plot(t, trial.trace["force_n"], color="black", lw=0.8, label="measured" if row == column == 0 else None)
            if np.any(np.asarray(trial.trace["target_n"]) != 0.0):
                axis.plot(t, trial.trace["target_n"], color="tab:red", lw=0.8, ls="--",
                          label="commanded f" if column == 0 else None)
            squeeze = "N/A" if trial.squeeze_success is None else ("ok" if trial.squeeze_success else "fail")
            axis.set_title(f"{label} / {name}\npp {'ok' if trial.pick_place_success else 'fail'}, squeeze {squeeze}",
                           fontsize=7)
            axis.set_ylim(0, 30)
            axis.tick_params(labelsize=6)
            if column == 0:
                axis.set_ylabel("grip force (N)", fontsize=7)
            if row == len(labels) - 1:
                axis.set_xlabel("time (s)", fontsize=7)
    handles, names = [], []
    for axis in axes.flat:
        for handle, name in zip(*axis.get_legend_handles_labels()):
            if name not in names:
                handles.append(handle)
                names.append(name)
    figure.legend(handles, names, loc="upper right", fontsize=7, ncol=5)
    figure.tight_layout(rect=(0, 0, 1, 0.95))
    figure.savefig(path, dpi=110)
    plt.close(figure)


def write_report(results, objects, rows, trials, seed, out_dir: pathlib.Path, elapsed_s: float):
    out_dir.mkdir(parents=True, exist_ok=True)
    labels = [row.label for row in rows]
    table = summarize(results, objects, labels)
    report = {"rows": [asdict(row) for row in rows], "objects": list(objects), "trials": trials, "seed": seed,
              "seed_stream": EVAL_SEED_STREAM, "table": table, "elapsed_s": elapsed_s,
              "trials_per_s": len(results) / max(elapsed_s, 1e-9),
              "trials_detail": [{k: v for k, v in asdict(r).items() if k != "trace"} for r in results]}
    json_path = out_dir / "sim_eval.json"
    json_path.write_text(json.dumps(report, indent=2))
    (out_dir / "sim_eval.md").write_text(table_markdown(table, objects) + "\n")
    png_path = out_dir / "sim_eval_traces.png"
    plot_traces(results, objects, labels, png_path)
    return table, json_path, png_path


def scripted_rows(controllers, plan_kind=None):
    """The oracle rows: each executor driven by its own plan, or all by `plan_kind`."""
    for kind in list(controllers) + ([plan_kind] if plan_kind else []):
        if kind not in PLAN_KINDS:
            raise ValueError(f"unknown controller {kind!r}; choose from {PLAN_KINDS}")
    return [Row(f"oracle {kind}" + (f" ({plan_kind} plan)" if plan_kind and plan_kind != kind else ""), kind,
                plan=plan_kind or kind) for kind in controllers]


def run(rows, objects, trials, seed, out_dir, config=ControllerConfig(), progress=None, videos: bool = True):
    unknown = [n for n in objects if n not in OBJECTS]
    if unknown:
        raise ValueError(f"unknown objects {unknown}; Table-2 objects are {list(OBJECTS)}")
    labels = [row.label for row in rows]
    if len(set(labels)) != len(labels):
        raise ValueError(f"two rows share a label: {labels}; name them with --policy LABEL=CKPT")
    out_dir = pathlib.Path(out_dir)
    start = time.perf_counter()
    results = evaluate(rows, objects, trials, seed, config, progress, out_dir / "videos" if videos else None)
    return results, write_report(results, objects, rows, trials, seed, out_dir, time.perf_counter() - start)
