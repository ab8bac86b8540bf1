"""The driver subcommands of the `forceband` CLI: emulate, demo, drivers."""
import argparse

NODES = {
    "cyton": ("cyton_node", "OpenBCI Cyton sEMG -> forceband_msgs/EmgSamples on /forceband/emg"),
    "imu": ("imu_node", "IMU board -> sensor_msgs/Imu on /forceband/imu (orientation fused on the host)"),
    "fsr": ("fingertip_force_node", "fingertip FSRs -> forceband_msgs/FingerForces on /forceband/fingertip_force"),
}


def register(subparsers):
    """Adds the driver subcommands."""
    emulate = subparsers.add_parser(
        "emulate", help="run an emulated Cyton, IMU board or FSR board on a pseudo-terminal",
        description="Create a pseudo-terminal that speaks the real device protocol and make LINK a "
        "symlink to it, streaming the synthetic subject in real time (250 Hz). Point a driver node "
        "(port:=LINK) or any client (e.g. BrainFlow's Cyton board, serial_port=LINK) at it. Runs "
        "until Ctrl-C.", formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    emulate.add_argument("device", choices=tuple(NODES), help="which device to emulate")
    emulate.add_argument("--link", required=True, help="path of the symlink to create, e.g. /tmp/forceband/cyton")
    emulate.add_argument("--daisy", action="store_true", help="Cyton only: Daisy fitted, 16 channels at 125 Hz")
    emulate.add_argument("--lead-off", type=int, nargs="*", default=[], metavar="CH",
                         help="Cyton only: channels (1-based) whose electrode is off (they read railed)")
    emulate.add_argument("--garbage-rate", type=float, default=0.0,
                         help="probability per packet of injected random bytes or a truncated packet")
    emulate.add_argument("--drop-rate", type=float, default=0.0, help="probability per packet of dropping it")
    emulate.add_argument("--unplug-after", type=float, default=0.0, metavar="S",
                         help="unplug (remove the link, close the pty) S seconds after start; 0 = never")
    emulate.add_argument("--unplug-for", type=float, default=2.0, metavar="S", help="replug after S seconds")
    emulate.add_argument("--user", type=int, default=0, help="synthetic subject (user index)")
    emulate.add_argument("--seed", type=int, default=0,
                         help="subject seed; use the same --user/--seed for all three emulators")
    emulate.add_argument("--epoch", type=float, default=None, metavar="UNIX_S",
                         help="shared start time of the subject's clock (give all three emulators the same)")
    emulate.set_defaults(func=run_emulate)

    demo = subparsers.add_parser(
        "demo", help="live demo: three emulators + the three driver nodes, shown in the terminal",
        description="Start the Cyton, IMU and FSR emulators and the three driver nodes (their "
        "console_scripts, as `ros2 run` would), then show live per-channel EMG RMS, IMU roll/pitch/yaw "
        "and fingertip forces with sample rates and lost-sample counters. Without a terminal it "
        "prints one line every 2 s.", formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    demo.add_argument("--duration", type=float, default=20.0, help="seconds to run (Ctrl-C stops earlier)")
    demo.add_argument("--daisy", action="store_true", help="16-channel Cyton + Daisy")
    demo.add_argument("--user", type=int, default=0)
    demo.add_argument("--seed", type=int, default=0)
    demo.add_argument("--garbage-rate", type=float, default=0.0, help="inject garbage into every stream")
    demo.add_argument("--drop-rate", type=float, default=0.0, help="drop packets of every stream")
    demo.add_argument("--unplug-after", type=float, default=0.0, metavar="S",
                      help="unplug the IMU board after S seconds (0 = never) to show the reconnect")
    demo.set_defaults(func=run_demo)

    drivers = subparsers.add_parser("drivers", help="list the driver nodes, their topics and parameter files",
                                    description="List the driver nodes with what they publish and where "
                                    "their parameter YAML is.")
    drivers.set_defaults(func=run_drivers)


def run_emulate(args) -> int:
    import signal
    import sys
    import threading

    from forceband_driver.emulators.factory import make_emulator
    from forceband_driver.emulators.pty_device import Faults

    if (args.daisy or args.lead_off) and args.device != "cyton":
        print("--daisy and --lead-off apply to the Cyton only", file=sys.stderr)
        return 2
    faults = Faults(args.garbage_rate, args.drop_rate, args.unplug_after, args.unplug_for)
    try:
        faults.validate()
        emulator = make_emulator(args.device, args.link, user=args.user, seed=args.seed, daisy=args.daisy,
                                 faults=faults, epoch_ns=None if args.epoch is None else int(args.epoch * 1e9),
                                 lead_off_channels=args.lead_off)
        emulator.start()
    except (ValueError, OSError) as error:
        print(f"forceband emulate: {error}", file=sys.stderr)
        return 2
    print(f"emulated {args.device}{' + daisy' if args.daisy else ''} on {args.link} -> "
          f"{emulator.link.path.resolve()} (Ctrl-C to stop)", flush=True)
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    try:
        stop.wait()
    except KeyboardInterrupt:
        pass
    finally:
        emulator.stop()
    return 0


def run_demo(args) -> int:
    from forceband_driver.demo import run

    return run(args)


def run_drivers(args) -> int:
    from forceband_driver.ros_common import config_file

    for device, (node, what) in NODES.items():
        print(f"{node:22} {what}\n{'':22} parameters: {config_file('forceband_driver', node)}\n"
              f"{'':22} emulator:   forceband emulate {device} --link /tmp/forceband/{device}")
    return 0
