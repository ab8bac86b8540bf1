"""`forceband demo`: the three emulators (threads here) and the three driver nodes (their own
processes, exactly as `ros2 run` starts them), with the live dashboard subscribing to the topics."""
import os
import pathlib
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time

import numpy as np

from forceband_driver.commands import NODES
from forceband_driver.dashboard import Dashboard
from forceband_driver.emulators.factory import make_emulator
from forceband_driver.emulators.pty_device import Faults

REDRAW_S = 0.25
PLAIN_LINE_S = 2.0
HOME, CLEAR_LINE, CLEAR_BELOW = "\x1b[H", "\x1b[K", "\x1b[J"


def node_command(device: str, link: pathlib.Path, daisy: bool):
    node, _ = NODES[device]
    command = [sys.executable, "-m", f"forceband_driver.nodes.{node}", "--ros-args", "-p", f"port:={link}",
               "-p", "retry_s:=0.5"]
    if daisy and device == "cyton":
        command += ["-p", "daisy:=true"]
    return command


def run(args) -> int:
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    import rclpy
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
    from forceband_msgs.msg import EmgSamples, FingerForces
    from rclpy.executors import SingleThreadedExecutor
    from sensor_msgs.msg import Imu

    from forceband_driver.ros_common import STREAM_QOS, BackgroundSpinner
    from forceband_driver.schema import TOPIC_DIAGNOSTICS, TOPIC_EMG, TOPIC_FINGERTIP_FORCE, TOPIC_IMU

    workdir = pathlib.Path(tempfile.mkdtemp(prefix="forceband-demo-"))
    epoch_ns = time.time_ns()
    emulators, processes = [], []
    dashboard = Dashboard()
    lock = threading.Lock()
    context = rclpy.Context()
    rclpy.init(context=context)
    executor = SingleThreadedExecutor(context=context)
    spinner = BackgroundSpinner(executor)
    interactive = sys.stdout.isatty()
    if interactive:
        sys.stdout.write("\x1b[2J")
    keep_logs = False
    try:
        for device in NODES:
            faults = Faults(args.garbage_rate, args.drop_rate,
                            args.unplug_after if device == "imu" else 0.0, 2.0)
            emulator = make_emulator(device, workdir / device, user=args.user, seed=args.seed,
                                     daisy=args.daisy and device == "cyton", faults=faults, epoch_ns=epoch_ns)
            emulators.append(emulator.start())
        for device in NODES:
            log = open(workdir / f"{NODES[device][0]}.log", "w")
            processes.append((subprocess.Popen(node_command(device, workdir / device, args.daisy), stdout=log,
                                               stderr=subprocess.STDOUT, start_new_session=True), log))

        node = rclpy.create_node("forceband_demo_dashboard", context=context)

        def on_emg(message):
            data = np.asarray(message.data, dtype=np.float32).reshape(message.num_samples, -1)
            with lock:
                dashboard.add_emg(message.first_sample_index, message.channel_names, data)

        imu_index = [0]

        def on_imu(message):
            q = message.orientation
            with lock:
                dashboard.add_imu(imu_index[0], (q.w, q.x, q.y, q.z))
            imu_index[0] += 1

        def on_force(message):
            forces = np.asarray(message.force, dtype=np.float32).reshape(message.num_samples, -1)
            with lock:
                dashboard.add_force(message.first_sample_index, forces)

        def on_diagnostics(message):
            for status in message.status:
                node_name, _, concern = status.name.partition(": ")
                device = next((d for d, (n, _) in NODES.items() if n == node_name), None)
                if device and concern == "connection":
                    state = next((kv.value for kv in status.values if kv.key == "state"), "?")
                    with lock:
                        dashboard.set_state(device, state if status.level == DiagnosticStatus.OK
                                            else f"{state}: {status.message[:70]}")

        node.create_subscription(EmgSamples, TOPIC_EMG, on_emg, STREAM_QOS)
        node.create_subscription(Imu, TOPIC_IMU, on_imu, STREAM_QOS)
        node.create_subscription(FingerForces, TOPIC_FINGERTIP_FORCE, on_force, STREAM_QOS)
        node.create_subscription(DiagnosticArray, TOPIC_DIAGNOSTICS, on_diagnostics, 50)
        executor.add_node(node)

        start = time.monotonic()
        next_plain = 0.0
        while (elapsed := time.monotonic() - start) < args.duration:
            for process, _ in processes:
                if process.poll() is not None:
                    raise RuntimeError(f"a driver node exited (code {process.returncode}); see {workdir}")
            with lock:
                if interactive:
                    frame = dashboard.render(elapsed, args.duration).replace("\n", CLEAR_LINE + "\n")
                    sys.stdout.write(HOME + frame + CLEAR_LINE + "\n" + CLEAR_BELOW)
                    sys.stdout.flush()
                elif elapsed >= next_plain:
                    print(dashboard.summary_line(elapsed), flush=True)
                    next_plain += PLAIN_LINE_S
            time.sleep(REDRAW_S)
    except KeyboardInterrupt:
        print("\nstopping", flush=True)
    except RuntimeError as error:
        print(f"forceband demo: {error}", file=sys.stderr)
        keep_logs = True
        return 1
    finally:
        for process, log in processes:
            if process.poll() is None:
                process.send_signal(signal.SIGINT)
        for process, log in processes:
            try:
                process.wait(timeout=5.0)
            except subprocess.TimeoutExpired:
                process.kill()
                process.wait()
            log.close()
        spinner.stop()
        executor.shutdown(timeout_sec=2.0)
        context.try_shutdown()
        for emulator in emulators:
            emulator.stop()
        if not keep_logs:
            shutil.rmtree(workdir, ignore_errors=True)
    with lock:
        print(f"\nreceived: EMG {dashboard.emg.total} samples ({dashboard.emg.lost} lost), IMU "
              f"{dashboard.imu.total} ({dashboard.imu.lost} lost), force {dashboard.force.total} "
              f"({dashboard.force.lost} lost)")
    return 0
