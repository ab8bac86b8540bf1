"""The robot-side subcommands of the `forceband` CLI (heavy imports stay inside the handlers)."""
import argparse
import pathlib
import sys

STAGE_NAMES = ("demos", "emg-data", "emg-train", "calibrate", "label", "retarget", "policies", "sim-eval", "table2")
POLICY_SLUGS = ("force", "continuous", "binary", "force_true_forces", "force_no_force_token")
"""forceband_ur5.experiment.STAGES and the POLICIES rows' slugs (repeated here so --help needs no import of the
experiment; test_experiment checks they agree)."""
NODES = ("arm_node", "gripper_node", "tip_force_node", "force_controller_node", "plan_player_node", "sim_scene_node")


def policy_rows(specs, temporal_ensemble_coeff: float = None, noise_scale: float = None):
    """--policy [LABEL=]CKPT -> sim_eval.Row, the executor the checkpoint's variant names (ValueError if unusable);
    temporal_ensemble_coeff: how its chunks are executed (None: the newest chunk alone); noise_scale: the flow's
    starting noise (None: forceband_policy.runtime.NOISE_SCALE)."""
    from forceband_ur5.sim_eval import Row

    rows = []
    for spec in specs:
        from forceband_ur5.policy_driver import load_runner

        label, _, path = spec.rpartition("=") if "=" in spec else ("", "", spec)
        if not pathlib.Path(path).exists():
            raise ValueError(f"--policy {spec}: no checkpoint at {path} (train one with `forceband policy train`)")
        try:
            variant = load_runner(path).variant
        except Exception as error:  # the checkpoint loader's own errors say what is wrong with the file
            raise ValueError(f"--policy {spec}: {error}") from None
        rows.append(Row(label or f"{variant} (learned)", variant, checkpoint=path,
                        temporal_ensemble_coeff=temporal_ensemble_coeff, noise_scale=noise_scale))
    return rows


def _sim_eval(args) -> int:
    from tqdm import tqdm

    from forceband_driver.objects import OBJECTS
    from forceband_ur5.sim_eval import run, scripted_rows, table_text

    objects = list(OBJECTS) if args.objects == ["all"] else args.objects
    controller = args.controller or ("none" if args.policy else "force")
    controllers = {"all": ["binary", "continuous", "force"], "none": []}.get(controller, [controller])
    if args.trials < 1:
        print("--trials must be at least 1", file=sys.stderr)
        return 2
    try:
        coefficient = args.temporal_ensemble if args.temporal_ensemble >= 0 else None
        from forceband_policy.runtime import NOISE_SCALE_RULE, valid_noise_scale

        if args.noise_scale is not None and not valid_noise_scale(args.noise_scale):
            raise ValueError(f"--noise-scale: {NOISE_SCALE_RULE}, got {args.noise_scale}")
        rows = scripted_rows(controllers, args.plan) + policy_rows(args.policy, coefficient, args.noise_scale)
        if not rows:
            raise ValueError("nothing to evaluate: give --policy CKPT or a --controller other than none")
        with tqdm(total=len(objects) * len(rows) * args.trials, desc="sim-eval", unit="trial",
                  disable=args.quiet) as progress:
            results, (table, json_path, png_path) = run(rows, objects, args.trials, args.seed, args.out,
                                                        progress=progress, videos=not args.no_video)
    except ValueError as error:
        print(f"sim-eval: {error}", file=sys.stderr)
        return 2
    print(table_text(table, objects))
    print(f"wrote {json_path}, {json_path.with_suffix('.md')} and {png_path}"
          + ("" if args.no_video or not args.policy else f"; rollout videos in {pathlib.Path(args.out) / 'videos'}"))
    return 0


def _experiment(args) -> int:
    from forceband_ur5.experiment import Experiment, ExperimentConfig, ExperimentError

    for name in ("demos_per_object", "trials", "emg_users", "emg_steps", "calibration_steps", "threads"):
        if getattr(args, name) < 1:
            print(f"experiment: --{name.replace('_', '-')} must be at least 1", file=sys.stderr)
            return 2
    if args.steps is not None and args.steps < 1:
        print("experiment: --steps must be at least 1", file=sys.stderr)
        return 2
    from forceband_driver.objects import OBJECTS

    unknown = [n for n in args.objects if n != "all" and n not in OBJECTS]
    if unknown:
        print(f"experiment: unknown objects {unknown}; Table-2 objects are {list(OBJECTS)}", file=sys.stderr)
        return 2
    config = ExperimentConfig(out=args.out, objects=args.objects, demos_per_object=args.demos_per_object,
                              trials=args.trials, policy_steps=args.steps, policy_config=args.policy_config,
                              emg_users=args.emg_users, emg_minutes=args.emg_minutes,
                              calibration_minutes=args.calibration_minutes, emg_steps=args.emg_steps,
                              calibration_steps=args.calibration_steps, threads=args.threads, seed=args.seed,
                              quiet=args.quiet, policies=args.policies)
    try:
        Experiment(config).run(only=args.stage)
    except ExperimentError as error:
        print(f"experiment: {error}", file=sys.stderr)
        return 1
    return 0


def _emulate_gripper(args) -> int:
    import time

    from forceband_ur5.robotiq.emulator import UrcapEmulator
    from forceband_ur5.robotiq.modbus_emulator import ModbusRtuEmulator

    try:
        emulator = ModbusRtuEmulator(args.object) if args.modbus else UrcapEmulator(port=args.port,
                                                                                     object_name=args.object)
    except (ValueError, OSError) as error:
        print(f"emulate-gripper: {error}", file=sys.stderr)
        return 2
    with emulator:
        where = (f"Modbus RTU on {emulator.port} (gripper_node -p transport:=modbus -p serial_port:={emulator.port})"
                 if args.modbus else f"URCap socket on 127.0.0.1:{emulator.port}")
        print(f"Robotiq 2F-85 emulator: {where}; object between the jaws: {args.object or 'none'}; Ctrl-C stops",
              flush=True)
        try:
            while True:
                time.sleep(0.5)
        except KeyboardInterrupt:
            pass
    return 0


class _PlanDriven:
    """robot-sim's driver node when a scripted plan stands in for the policy."""

    def __init__(self, args, Parameter):
        from forceband_ur5.nodes.plan_player_node import PlanPlayerNode

        self.node = PlanPlayerNode(parameter_overrides=[Parameter("object", value=args.object),
                                                        Parameter("plan", value=args.plan)])
        self.nodes = [self.node]

    @property
    def done(self) -> bool:
        return self.node.done

    @property
    def time_s(self) -> float:
        return self.node.tau

    @property
    def stage(self) -> str:
        return self.node.stage


class _PolicyDriven:
    """robot-sim's driver when a learned policy runs: policy_node plus the simulated camera and tracker."""

    def __init__(self, args, Parameter):
        from forceband_policy.nodes.policy_node import PolicyNode
        from forceband_ur5.nodes.sim_scene_node import SimSceneNode
        from forceband_ur5.policy_driver import POLICY_TIME_LIMIT_S

        self.node = PolicyNode(parameter_overrides=[Parameter("checkpoint", value=str(args.policy)),
                                                    Parameter("object", value=args.object)])
        # after policy_node: its torch import must be complete before the scene's render thread starts
        self.scene = SimSceneNode(parameter_overrides=[Parameter("object", value=args.object),
                                                       Parameter("seed", value=args.seed)])
        self.nodes = [self.scene, self.node]
        self.limit_s = POLICY_TIME_LIMIT_S

    @property
    def done(self) -> bool:
        return self.node.live.policy_time_s >= self.limit_s

    @property
    def time_s(self) -> float:
        return self.node.live.policy_time_s

    @property
    def stage(self) -> str:
        return "carried" if self.scene.carried else "free"


def _robot_sim(args) -> int:
    """The whole robot-side node graph in one process, on emulated hardware, driven by a scripted plan or a
    learned policy."""
    import time

    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.parameter import Parameter

    from forceband_driver.objects import OBJECTS
    from forceband_driver.ros_common import BackgroundSpinner, ParameterError
    from forceband_driver.schema import TOPIC_FORCE_CONTROLLER_STATE
    from forceband_msgs.msg import ForceControllerState
    from forceband_ur5.arm.sim_arm import SimArm
    from forceband_ur5.nodes.arm_node import ArmNode
    from forceband_ur5.nodes.force_controller_node import GIL_SWITCH_INTERVAL_S, ForceControllerNode
    from forceband_ur5.nodes.gripper_node import GripperNode
    from forceband_ur5.nodes.tip_force_node import TipForceNode
    from forceband_ur5.robotiq.emulator import UrcapEmulator
    from forceband_ur5.tipforce.sources import EmulatorSource
    from forceband_ur5.world.gripper import STROKE_MM
    from forceband_ur5.world.scene import HOME_POSITION_M, START_APERTURE_MM
    from forceband_ur5.world.tcp import KinematicTcp

    if args.object not in OBJECTS:
        print(f"robot-sim: unknown object {args.object!r}; Table-2 objects are {list(OBJECTS)}", file=sys.stderr)
        return 2
    if args.policy is not None and not pathlib.Path(args.policy).is_file():
        print(f"robot-sim: no checkpoint at {args.policy} (train one with `forceband policy train`)", file=sys.stderr)
        return 2
    sys.setswitchinterval(GIL_SWITCH_INTERVAL_S)
    rclpy.init()
    states, peaks = [], {}
    # A learned policy starts as its demonstrations (and sim-eval's trials) start: jaws at the resting opening.
    start_aperture_mm = START_APERTURE_MM if args.policy else STROKE_MM
    with UrcapEmulator(object_name=args.object, aperture_mm=start_aperture_mm) as emulator:
        try:
            driver = (_PolicyDriven if args.policy else _PlanDriven)(args, Parameter)
        except ParameterError as error:
            print(f"robot-sim: {error}", file=sys.stderr)
            rclpy.try_shutdown()
            return 2
        arm = SimArm(KinematicTcp(HOME_POSITION_M)) if args.policy else None
        nodes = [GripperNode(parameter_overrides=[Parameter("port", value=emulator.port),
                                                  Parameter("poll_rate_hz", value=100.0)]),
                 TipForceNode(source=EmulatorSource(emulator.device, (0, 0, 1, 1))),
                 ForceControllerNode(parameter_overrides=[Parameter("stale_after_s", value=args.stale_after)]),
                 ArmNode(arm=arm, parameter_overrides=[Parameter("backend", value="sim")]), *driver.nodes]
        nodes[-1].create_subscription(ForceControllerState, TOPIC_FORCE_CONTROLLER_STATE, states.append, 100)
        executor = SingleThreadedExecutor()
        for node in nodes:
            executor.add_node(node)
        spinner = BackgroundSpinner(executor)
        deadline = time.monotonic() + args.timeout
        try:
            while not driver.done and time.monotonic() < deadline:
                time.sleep(0.5)
                if states:
                    state = states[-1]
                    peaks[driver.stage] = max(peaks.get(driver.stage, 0.0), state.measured_force_n or 0.0)
                    print(f"t={driver.time_s:5.2f}s {driver.stage:7s} {state.phase_name:9s} "
                          f"paused={int(state.policy_paused)} target={state.target_force_n:5.2f} N "
                          f"measured={state.measured_force_n:5.2f} N aperture={state.aperture_mm:5.1f} mm {state.message}",
                          flush=True)
        except KeyboardInterrupt:
            pass
        finally:
            spinner.stop()
            for node in nodes:
                node.destroy_node()
            executor.shutdown(timeout_sec=2.0)
            rclpy.try_shutdown()
    print("peak measured grip force per stage: " + ", ".join(f"{k} {v:.1f} N" for k, v in peaks.items()))
    if args.policy:
        world = driver.scene.world
        print(f"camera frames published: {driver.scene.frames}; object at ({world.object_xy[0]:.3f}, "
              f"{world.object_xy[1]:.3f}) m, target ({world.target_xy[0]:.3f}, {world.target_xy[1]:.3f}) m")
    if not driver.done:
        print(f"robot-sim: the {'policy' if args.policy else 'plan'} did not finish within {args.timeout} s",
              file=sys.stderr)
        return 1
    return 0


def _run_node(args) -> int:
    import importlib

    module = importlib.import_module(f"forceband_ur5.nodes.{args.node}")
    ros_args = [a for a in args.ros_args if a != "--ros-args"]
    return module.main([f"forceband ur5-node {args.node}"] + (["--ros-args", *ros_args] if ros_args else []))


def register(subparsers) -> None:
    sim = subparsers.add_parser(
        "sim-eval", help="Table-2 pick-squeeze-place evaluation in the simulator: learned policies and scripted "
        "oracle rows (JSON, markdown, force-trace PNG, rollout videos)",
        description="Runs pick-squeeze-place trials on the simulated UR5 + Robotiq 2F-85 + Paxini setup for each "
        "object of paper Table 2, on layouts (object position and yaw, target) drawn from an evaluation seed "
        "stream the demonstrations never use, and prints pick-and-place / squeeze successes per object. "
        "--policy CKPT runs a learned policy closed-loop on the simulated camera (its variant picks the executor); "
        "--controller picks scripted oracle rows: binary (open/close gripper), continuous (aperture retargeted "
        "from video) or force (pre-grasp + force PD, the paper's method).")
    sim.add_argument("--policy", action="append", default=[], metavar="[LABEL=]CKPT",
                     help="a policy checkpoint (`forceband policy train`); repeat for rows side by side")
    sim.add_argument("--controller", choices=("binary", "continuous", "force", "all", "none"), default=None,
                     help="scripted oracle rows; 'all' runs the three (default: force, or none with --policy)")
    sim.add_argument("--plan", choices=("binary", "continuous", "force"), default=None,
                     help="scripted policy driving the executor (default: the executor's own plan), e.g. "
                     "--controller force --plan binary shows the force controller without a force channel")
    sim.add_argument("--temporal-ensemble", type=float, default=-1.0, metavar="M",
                     help="learned rows: average the chunks that cover each step with ACT's weights exp(-M i), as "
                     "policy_node's temporal_ensemble_coeff does (ACT: 0.01); < 0, the default, executes the newest "
                     "chunk alone")
    sim.add_argument("--noise-scale", type=float, default=None, metavar="S",
                     help="learned rows: scale of the Gaussian noise the flow starts from, as policy_node's "
                     "noise_scale (0, the default, integrates from its centre: one deterministic chunk per "
                     "observation; 1 samples the learned distribution)")
    sim.add_argument("--objects", nargs="+", default=["all"], help="Table-2 object names, or 'all'")
    sim.add_argument("--trials", type=int, default=10, help="trials per object (default 10, as in Table 2)")
    sim.add_argument("--seed", type=int, default=0)
    sim.add_argument("--out", type=pathlib.Path, default=pathlib.Path("out/sim_eval"),
                     help="folder for sim_eval.json / .md, sim_eval_traces.png and videos/ (default out/sim_eval)")
    sim.add_argument("--no-video", action="store_true", help="no rollout videos of the learned rows")
    sim.add_argument("--quiet", action="store_true", help="no progress bar")
    sim.set_defaults(func=_sim_eval)

    experiment = subparsers.add_parser(
        "experiment", help="the paper's experiments end to end on the simulator (table2: Table 2 with learned "
        "policies)",
        description="Runs an experiment as a chain of forceband commands, each printed as it runs and each "
        "skipped when its outputs exist (a rerun takes seconds; an interrupted run continues).")
    experiments = experiment.add_subparsers(dest="experiment", required=True, metavar="<experiment>")
    table2 = experiments.add_parser(
        "table2", help="demos -> EMG2Force labels -> retarget -> policy training -> sim-eval -> Table 2",
        description="simulate-demos (the synthetic user03) -> simulate-dataset + EMG2Force pre-training (user03 "
        "left out) + calibration on user03 -> label every demonstration bag -> retarget (EMG2Force forces, and "
        "the simulator's true forces for the ablation) -> policy train force / continuous / binary and the "
        "ablations (force on true forces, force without the force token) -> sim-eval on held-out layouts with the "
        "scripted oracle rows -> OUT/table2.md, table2.json, table2.png, videos/, experiment.json.")
    table2.add_argument("--out", type=pathlib.Path, default=pathlib.Path("out/table2"),
                        help="experiment folder (default out/table2)")
    table2.add_argument("--objects", nargs="+", default=["all"], help="Table-2 object names, or 'all'")
    table2.add_argument("--demos-per-object", type=int, default=15, help="demonstrations per object (default 15)")
    table2.add_argument("--trials", type=int, default=10, help="sim-eval trials per object (default 10)")
    table2.add_argument("--steps", type=int, default=None,
                        help="policy training steps (default: forceband_policy/config/train_default.yaml)")
    table2.add_argument("--policy-config", default=None, help="YAML of PolicyConfig settings for every policy")
    table2.add_argument("--emg-users", type=int, default=6,
                        help="simulated users for EMG2Force (user03 is the demonstrator, the rest pre-train)")
    table2.add_argument("--emg-minutes", type=float, default=3.0, help="pre-training minutes per user")
    table2.add_argument("--calibration-minutes", type=float, default=10.0, help="calibration session per user")
    table2.add_argument("--emg-steps", type=int, default=1200, help="EMG2Force pre-training steps")
    table2.add_argument("--calibration-steps", type=int, default=300, help="EMG2Force calibration steps")
    table2.add_argument("--policies", nargs="+", default=None, choices=POLICY_SLUGS,
                        help="learned rows to train and evaluate (default: all five)")
    table2.add_argument("--threads", type=int, default=1, help="CPU threads of every training step (default 1)")
    table2.add_argument("--seed", type=int, default=0)
    table2.add_argument("--stage", choices=STAGE_NAMES, default=None,
                        help="run only this stage (the ones before it must be done)")
    table2.add_argument("--quiet", action="store_true", help="print no commands")
    table2.set_defaults(func=_experiment)

    emulate = subparsers.add_parser(
        "emulate-gripper", help="Robotiq 2F-85 URCap socket emulator on 127.0.0.1 (for gripper_node without hardware)",
        description="Serves the Robotiq URCap text protocol (SET/GET ACT GTO POS SPE FOR OBJ STA) on 127.0.0.1, or "
        "Modbus RTU on a pseudo-terminal (--modbus), with the simulator's 2F-85 dynamics, optionally with a "
        "Table-2 object between the jaws.")
    emulate.add_argument("--port", type=int, default=63352, help="TCP port on 127.0.0.1 (URCap)")
    emulate.add_argument("--modbus", action="store_true", help="serve Modbus RTU on a pseudo-terminal instead")
    emulate.add_argument("--object", default=None, help="Table-2 object between the jaws (default: none)")
    emulate.set_defaults(func=_emulate_gripper)

    robot = subparsers.add_parser(
        "robot-sim", help="the robot node graph on emulated hardware, driven by a scripted plan or a learned policy",
        description="Starts gripper_node (on the URCap emulator with a Table-2 object between the jaws), "
        "tip_force_node (sim sensors), force_controller_node, arm_node (sim UR5) and plan_player_node (the "
        "policy stand-in, honouring the pre-grasp pause) in one process and prints the controller's state. With "
        "--policy CKPT, forceband_policy's policy_node drives it instead, on the images and object poses of "
        "sim_scene_node (the simulated camera and tracker of one seeded layout), for the policy's time budget.")
    robot.add_argument("--object", default="mustard", help="Table-2 object (default mustard)")
    robot.add_argument("--plan", choices=("binary", "continuous", "force"), default="force",
                       help="scripted plan standing in for the policy (without --policy)")
    robot.add_argument("--policy", type=pathlib.Path, default=None, metavar="CKPT",
                       help="run this learned policy (policy_node) instead of the plan, with sim_scene_node "
                       "publishing the simulated camera and object poses")
    robot.add_argument("--seed", type=int, default=0, help="layout seed of the simulated scene (with --policy)")
    robot.add_argument("--timeout", type=float, default=60.0, help="give up after this many seconds")
    robot.add_argument("--stale-after", type=float, default=0.1,
                       help="force controller stale-force limit in s (default 0.1, as in force_controller_node.yaml)")
    robot.set_defaults(func=_robot_sim)

    node = subparsers.add_parser(
        "ur5-node", help="run one robot-side ROS node (same as `ros2 run forceband_ur5 <node>`)",
        description="Starts arm_node, gripper_node, tip_force_node, force_controller_node or plan_player_node with its YAML "
        "parameters; extra arguments after the node name go to ROS (e.g. -p backend:=sim).")
    node.add_argument("node", choices=NODES)
    node.add_argument("ros_args", nargs=argparse.REMAINDER, help="ROS arguments, e.g. -p backend:=sim")
    node.set_defaults(func=_run_node)
