"""Benchmark: emulated Cyton -> cyton_node (its own process) -> /forceband/emg, for 8 channels at
250 Hz and 16-channel Daisy at 125 Hz. Reports samples received vs sent (equal when nothing is
injected, apart from the last, still incomplete block; counted from the first sample published
after the listener's subscription matched), serial-byte-to-topic latency (from the
emulator writing a block's last packet to the subscriber receiving the block) p50/p99, and the
node's CPU use (psutil, % of one core).

    .venv/bin/python test/bench/bench_cyton.py                # 10 minutes per mode
    .venv/bin/python test/bench/bench_cyton.py --minutes 2
"""
import argparse
import os
import pathlib
import subprocess
import sys
import tempfile
import threading
import time

os.environ.setdefault("ROS_DOMAIN_ID", str(101 + os.getpid() % 100))
os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")

import numpy as np  # noqa: E402
import psutil  # noqa: E402


def run_mode(daisy: bool, seconds: float, block_size: int, workdir: pathlib.Path):
    import rclpy
    from forceband_msgs.msg import EmgSamples
    from rclpy.executors import SingleThreadedExecutor

    from forceband_driver.emulators.factory import make_emulator
    from forceband_driver.ros_common import STREAM_QOS
    from forceband_driver.schema import TOPIC_EMG

    link = workdir / ("cyton_daisy" if daisy else "cyton")
    emulator = make_emulator("cyton", link, daisy=daisy, record_times=True).start()
    received = []
    context = rclpy.Context()
    rclpy.init(context=context)
    listener = rclpy.create_node("bench_listener", context=context)
    listener.create_subscription(
        EmgSamples, TOPIC_EMG,
        lambda m: received.append((m.first_sample_index, m.num_samples, time.time_ns())), STREAM_QOS)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(listener)
    spinner = threading.Thread(target=executor.spin, daemon=True)
    spinner.start()
    node = subprocess.Popen([sys.executable, "-m", "forceband_driver.nodes.cyton_node", "--ros-args",
                             "-p", f"port:={link}", "-p", f"daisy:={'true' if daisy else 'false'}",
                             "-p", f"block_size:={block_size}", "--log-level", "warn"])
    process = psutil.Process(node.pid)
    try:
        while not received:
            if node.poll() is not None:
                raise SystemExit(f"cyton_node exited with {node.returncode}")
            time.sleep(0.05)
        cpu_start, wall_start = process.cpu_times(), time.monotonic()
        time.sleep(seconds)
        cpu_end, wall_end = process.cpu_times(), time.monotonic()
        emulator.stop()                                   # nothing more is sent after this
        time.sleep(1.0)                                   # let the last blocks arrive
    finally:
        node.terminate()
        node.wait(10)
        executor.shutdown(timeout_sec=2.0)
        context.try_shutdown()
        emulator.stop()
    packets_per_sample = 2 if daisy else 1
    starts = np.array([first for first, _, _ in received])
    # samples published before the listener's subscription matched are not anybody's loss
    sent = emulator.sent_samples // packets_per_sample - int(starts[0])
    got = sum(n for _, n, _ in received)
    sizes = np.array([n for _, n, _ in received])
    gaps = int(np.sum(starts[1:] - (starts[:-1] + sizes[:-1])))
    written = np.asarray(emulator.written_ns)
    last_packet = (starts + sizes) * packets_per_sample - 1
    latency_ms = (np.array([t for _, _, t in received]) - written[last_packet]) / 1e6
    cpu_s = (cpu_end.user + cpu_end.system) - (cpu_start.user + cpu_start.system)
    return {
        "mode": "16 ch Daisy, 125 Hz" if daisy else "8 ch, 250 Hz",
        "seconds": seconds, "sent": sent, "received": got, "pending": sent - got, "gaps": gaps,
        "p50": float(np.percentile(latency_ms, 50)), "p99": float(np.percentile(latency_ms, 99)),
        "max": float(latency_ms.max()), "cpu": 100.0 * cpu_s / (wall_end - wall_start),
    }


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--minutes", type=float, default=10.0, help="streaming time per mode")
    parser.add_argument("--block-size", type=int, default=10, help="cyton_node block_size")
    parser.add_argument("--modes", default="8ch,daisy", help="comma-separated: 8ch, daisy")
    args = parser.parse_args()
    results = []
    with tempfile.TemporaryDirectory(prefix="bench-cyton-") as workdir:
        for mode in args.modes.split(","):
            results.append(run_mode(mode == "daisy", args.minutes * 60.0, args.block_size, pathlib.Path(workdir)))
            print(f"done: {results[-1]}", flush=True)
    print(f"\ncyton_node benchmark ({args.minutes:g} min per mode, block_size {args.block_size}, "
          f"{os.cpu_count()} CPUs, {time.strftime('%Y-%m-%d')})\n")
    print("| mode | samples sent | received | in last partial block | index gaps | latency p50 (ms) "
          "| p99 (ms) | max (ms) | node CPU (% of a core) |")
    print("|---|---|---|---|---|---|---|---|---|")
    for r in results:
        print(f"| {r['mode']} | {r['sent']} | {r['received']} | {r['pending']} | {r['gaps']} | {r['p50']:.2f} "
              f"| {r['p99']:.2f} | {r['max']:.1f} | {r['cpu']:.1f} |")
    return 0 if all(0 <= r["pending"] < args.block_size and r["gaps"] == 0 for r in results) else 1


if __name__ == "__main__":
    sys.exit(main())
