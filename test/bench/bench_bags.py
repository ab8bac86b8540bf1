"""Benchmark of the bags package.

1. Sustained recording: a publisher process-side node streams 8-ch EMG blocks, per-sample IMU and
   fingertip-force blocks at 250 Hz plus 30 fps 640x480 JPEG video (synthetic subject frames) to the
   `recorder` node running as its own process, for --minutes. Reports messages published vs recorded
   (drops), first_sample_index gaps, the recorder's CPU (psutil, % of one core), its RSS and the disk
   write rate.
2. Reader throughput: `forceband_bags.dataset.read_session` over a simulated dataset of --read-hours
   (EMG + IMU + force, no video) and over the recorded bag (with video): hours of data per second.

    .venv/bin/python test/bench/bench_bags.py                 # 10 minutes of recording
    .venv/bin/python test/bench/bench_bags.py --minutes 2
"""
import argparse
import os
import pathlib
import statistics
import subprocess
import sys
import tempfile
import threading
import time

# 215..232: safe Linux domain ids that neither the test suite (10..99) nor the other benchmarks (101..200) use.
os.environ.setdefault("ROS_DOMAIN_ID", str(215 + os.getpid() % 18))
os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")

import numpy as np  # noqa: E402
import psutil  # noqa: E402

BLOCK = 10
VIDEO_FPS = 30.0


def _jpeg_frames(count=30):
    """Realistic JPEGs (the synthetic subject's egocentric view), encoded once so the publisher is cheap."""
    from forceband_driver.camera import encode_jpeg
    from forceband_driver.subject import SubjectStream, UserProfile, render_frame

    block = SubjectStream(UserProfile.from_seed(0)).read(int(count * 250 / VIDEO_FPS) + 1)
    return [encode_jpeg(render_frame(block, int(k * 250 / VIDEO_FPS))) for k in range(count)]


class Streams:
    """Publishes every stream at its real rate from one thread, catching up on the wall clock."""

    def __init__(self, node):
        from forceband_msgs.msg import EmgSamples, FingerForces
        from sensor_msgs.msg import CompressedImage, Imu

        from forceband_driver.ros_common import STREAM_QOS
        from forceband_driver.schema import TOPIC_CAMERA, TOPIC_EMG, TOPIC_FINGERTIP_FORCE, TOPIC_IMU

        self.types = EmgSamples, FingerForces, Imu, CompressedImage
        self.publishers = {name: node.create_publisher(kind, topic, STREAM_QOS) for name, kind, topic in (
            ("emg", EmgSamples, TOPIC_EMG), ("imu", Imu, TOPIC_IMU), ("force", FingerForces, TOPIC_FINGERTIP_FORCE),
            ("video", CompressedImage, TOPIC_CAMERA))}
        self.frames = _jpeg_frames()
        self.sent = {name: 0 for name in self.publishers}
        self.samples = 0
        self.stop = threading.Event()

    def matched(self):
        return all(p.get_subscription_count() > 0 for p in self.publishers.values())

    def _publish_block(self, stamp_ns):
        EmgSamples, FingerForces, Imu, CompressedImage = self.types
        first = self.samples
        sec, nanosec = divmod(stamp_ns, 10**9)
        rng = np.random.default_rng(first)
        emg = EmgSamples(sample_rate=250.0, first_sample_index=first, num_samples=BLOCK,
                         channel_names=["EPB", "ED", "EPL", "EI", "FDP", "FDS", "FCR", "FPL"],
                         data=rng.normal(0, 50, BLOCK * 8).astype(np.float32))
        emg.header.stamp.sec, emg.header.stamp.nanosec = sec, nanosec
        force = FingerForces(sample_rate=250.0, first_sample_index=first, num_samples=BLOCK,
                             force=rng.uniform(0, 5, BLOCK * 5).astype(np.float32))
        force.header = emg.header
        for k in range(BLOCK):
            imu = Imu()
            imu.header.stamp.sec, imu.header.stamp.nanosec = divmod(stamp_ns + k * 4_000_000, 10**9)
            imu.header.frame_id = "forceband_imu"
            imu.orientation.w = 1.0
            imu.linear_acceleration.z = 9.81
            self.publishers["imu"].publish(imu)
        self.publishers["emg"].publish(emg)
        self.publishers["force"].publish(force)
        self.sent["imu"] += BLOCK
        self.sent["emg"] += 1
        self.sent["force"] += 1
        self.samples += BLOCK

    def run(self, seconds):
        start_wall, start_ns = time.monotonic(), time.time_ns()
        frames_sent = 0
        while not self.stop.is_set():
            elapsed = time.monotonic() - start_wall
            if elapsed >= seconds:
                break
            while self.samples + BLOCK <= elapsed * 250:
                self._publish_block(start_ns + self.samples * 4_000_000)
            while frames_sent < elapsed * VIDEO_FPS:
                _, _, _, CompressedImage = self.types
                frame = CompressedImage(format="jpeg", data=self.frames[frames_sent % len(self.frames)])
                frame.header.stamp.sec, frame.header.stamp.nanosec = divmod(time.time_ns(), 10**9)
                self.publishers["video"].publish(frame)
                frames_sent += 1
                self.sent["video"] += 1
            time.sleep(0.005)


def bench_recording(minutes, workdir):
    import rclpy
    from diagnostic_msgs.msg import DiagnosticArray
    from rclpy.executors import SingleThreadedExecutor

    bag = workdir / "recording"
    recorder = subprocess.Popen([str(pathlib.Path(sys.executable).parent / "recorder"), "--ros-args",
                                 "-p", f"output_dir:={workdir}", "-p", "bag_name:=recording",
                                 "-p", "report_period_s:=1.0"], stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                text=True)
    context = rclpy.Context()
    rclpy.init(context=context)
    node = rclpy.create_node("bench_streams", context=context)
    counts = {}

    def on_diagnostics(array):
        for status in array.status:
            if status.name.startswith("recorder: "):
                counts[status.name.split(": ", 1)[1]] = {kv.key: int(kv.value) for kv in status.values}
    node.create_subscription(DiagnosticArray, "/diagnostics", on_diagnostics, 50)
    streams = Streams(node)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    threading.Thread(target=executor.spin, daemon=True).start()
    deadline = time.monotonic() + 60
    while not streams.matched() and time.monotonic() < deadline:
        time.sleep(0.1)
    time.sleep(1.0)
    foreign = {topic: node.count_publishers(topic) - 1 for topic in
               ("/forceband/emg", "/forceband/imu", "/forceband/fingertip_force", "/camera/image/compressed")}
    if any(foreign.values()):
        recorder.terminate()
        raise SystemExit(f"other publishers share ROS_DOMAIN_ID {os.environ['ROS_DOMAIN_ID']}: {foreign}; "
                         "set another ROS_DOMAIN_ID and rerun")
    process = psutil.Process(recorder.pid)
    cpu_start, wall_start = process.cpu_times(), time.monotonic()
    samples_cpu = []
    publisher = threading.Thread(target=streams.run, args=(minutes * 60.0,))
    publisher.start()
    last_cpu, last_wall = cpu_start, wall_start
    rss = []
    while publisher.is_alive():
        publisher.join(timeout=10.0)
        now_cpu, now_wall = process.cpu_times(), time.monotonic()
        samples_cpu.append(100 * (now_cpu.user + now_cpu.system - last_cpu.user - last_cpu.system)
                           / (now_wall - last_wall))
        rss.append(process.memory_info().rss / 2**20)
        last_cpu, last_wall = now_cpu, now_wall
    cpu_end, wall_end = process.cpu_times(), time.monotonic()
    topic_of = {"emg": "/forceband/emg", "imu": "/forceband/imu", "force": "/forceband/fingertip_force",
                "video": "/camera/image/compressed"}
    deadline = time.monotonic() + 30
    while time.monotonic() < deadline and any(counts.get(topic_of[n], {}).get("count") != streams.sent[n]
                                              for n in streams.sent):
        time.sleep(0.2)
    recorder.terminate()
    output, _ = recorder.communicate(timeout=60)
    executor.shutdown()
    node.destroy_node()
    context.try_shutdown()
    size = sum(f.stat().st_size for f in bag.iterdir())
    seconds = wall_end - wall_start
    cpu = 100 * (cpu_end.user + cpu_end.system - cpu_start.user - cpu_start.system) / seconds
    print(f"recording: {minutes:.1f} min, recorder exit {recorder.returncode}")
    for name, sent in streams.sent.items():
        got = counts.get(topic_of[name], {})
        print(f"  {topic_of[name]:<28} published {sent:>8}  recorded {got.get('count', 0):>8}  "
              f"dropped {sent - got.get('count', 0):>4}  gaps {got.get('gaps', 0)}")
    print(f"  recorder CPU: mean {cpu:.1f} % of one core, median of 10-s windows {statistics.median(samples_cpu):.1f} %,"
          f" max {max(samples_cpu):.1f} %; RSS median {statistics.median(rss):.0f} MiB")
    print(f"  disk: {size / 2**20:.1f} MiB in {seconds:.0f} s = {size / 2**20 / seconds:.2f} MiB/s")
    if recorder.returncode != 0:
        print(output[-2000:])
    return bag


def bench_reader(hours, workdir, recorded_bag):
    from forceband_bags.dataset import find_sessions, read_session
    from forceband_bags.simulate import simulate_dataset

    dataset = workdir / "dataset"
    started = time.monotonic()
    simulate_dataset(dataset, users=1, minutes=hours * 60, calibration_minutes=0, progress=False)
    simulated_s = time.monotonic() - started
    bags = find_sessions(dataset)
    timings = []
    for _ in range(3):
        started = time.monotonic()
        total = sum(read_session(bag).duration_s for bag in bags)
        timings.append(time.monotonic() - started)
    size = sum(f.stat().st_size for f in dataset.rglob("*") if f.is_file())
    best = statistics.median(timings)
    print(f"simulate-dataset: {hours:.2f} h of data in {simulated_s:.1f} s ({hours * 3600 / simulated_s:.0f}x real time)")
    print(f"reader (EMG+IMU+force, {len(bags)} bags, {size / 2**20:.0f} MiB): {total / 3600:.2f} h in "
          f"{best:.2f} s (median of 3) = {total / 3600 / best:.2f} h of data per second")
    if recorded_bag is not None and recorded_bag.exists():
        started = time.monotonic()
        session = read_session(recorded_bag)
        took = time.monotonic() - started
        print(f"reader (recorded bag with 30 fps video): {session.duration_s / 60:.1f} min in {took:.2f} s = "
              f"{session.duration_s / 3600 / took:.2f} h of data per second")


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--minutes", type=float, default=10.0, help="recording length (default 10)")
    parser.add_argument("--read-hours", type=float, default=1.0, help="simulated hours for the reader (default 1)")
    parser.add_argument("--skip-recording", action="store_true")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory(prefix="bench_bags_") as workdir:
        workdir = pathlib.Path(workdir)
        bag = None if args.skip_recording else bench_recording(args.minutes, workdir)
        bench_reader(args.read_hours, workdir, bag)


if __name__ == "__main__":
    main()
