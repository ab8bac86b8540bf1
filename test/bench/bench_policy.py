"""Benchmark of the flow-matching policy (scripts, not timed tests), at the default configuration
(forceband_policy/config/train_default.yaml; the weights are untrained, the compute is a trained one's).

1. Chunk: PolicyRunner.predict_chunk (one 50-step chunk, 10 Euler steps) on one CPU core (torch threads 1):
   p50 / p99 over --chunks calls after a warm-up. Target p99 < 50 ms.
2. Training: optimiser steps per second x batch size on the CPU, 1 and 2 threads (--train-steps steps after a
   warm-up), i.e. training samples/s; with it the wall time the default step budget takes.
3. Node: policy_node as its own process (the console script) on that checkpoint; this process plays the robot
   (camera 320x240 JPEG at 30 Hz, TCP pose, gripper, grip force, object poses, controller state) for --seconds.
   The node reports on /diagnostics, per re-plan, the time from the arrival of the image a chunk was computed
   from to the first action of that chunk (robot view + tokens + chunk, in the inference thread, while the
   125 Hz action stream goes on): p50 / p99 of those, and the action rate received here.

    .venv/bin/python test/bench/bench_policy.py
    .venv/bin/python test/bench/bench_policy.py --only chunk --chunks 500
    .venv/bin/python test/bench/bench_policy.py --checkpoint policies/force.pt --only chunk node
"""
import argparse
import os
import pathlib
import subprocess
import sys
import tempfile
import time

os.environ.setdefault("ROS_DOMAIN_ID", str(101 + os.getpid() % 100))
os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")   # as `forceband policy train` sets it

import numpy as np  # noqa: E402

VENV_BIN = pathlib.Path(sys.executable).parent


def synthetic_frames(count: int = 400, seed: int = 0):
    """Frames of the contract's shapes (random poses, images with a drawn square): for compute, not learning."""
    from forceband_retarget.rotations import make_pose
    from forceband_retarget.tokens import build_tokens

    from forceband_policy.data import Frames

    rng = np.random.default_rng(seed)
    position = rng.uniform([0.3, -0.3, 0.02], [0.7, 0.3, 0.3], (count, 3))
    hand = make_pose(np.broadcast_to(np.diag([1.0, -1.0, -1.0]), (count, 3, 3)), position)
    grasp, force = rng.uniform(0, 1, count), rng.uniform(0, 15, count)
    objects = make_pose(np.eye(3), rng.uniform([0.3, -0.3, 0.0], [0.7, 0.3, 0.0], (count, 3)))
    tokens = build_tokens(hand, grasp, force, [("object", objects), ("target", make_pose(np.eye(3), [0.5, 0.2, 0]))])
    state = np.concatenate([position, np.tile([1, 0, 0, 0, -1, 0], (count, 1)), grasp[:, None], force[:, None]], 1)
    images = rng.integers(0, 255, (count, 96, 128, 3), dtype=np.uint8)
    episodes = [{"observation.images.scene": images[i:i + 100], "observation.tokens": tokens[i:i + 100],
                 "observation.state": state[i:i + 100], "action": state[i:i + 100],
                 "valid": np.ones(len(state[i:i + 100]), bool)} for i in range(0, count, 100)]
    return Frames.from_episodes(episodes, ["ketchup"] * len(episodes))


def default_checkpoint(path: pathlib.Path, frames) -> pathlib.Path:
    from forceband_retarget.tokens import TOKEN_LAYOUT

    from forceband_policy.configuration import PolicyConfig
    from forceband_policy.train import train

    train(frames, PolicyConfig(steps=0, threads=1, device="cpu"), path, 10, TOKEN_LAYOUT, quiet=True)
    return path


def bench_chunk(checkpoint, frames, chunks: int) -> dict:
    import torch

    from forceband_policy.runtime import PolicyRunner

    torch.set_num_threads(1)
    runner = PolicyRunner(checkpoint)
    times = []
    for i in range(chunks + 20):
        j = i % len(frames.valid)
        started = time.perf_counter()
        runner.predict_chunk(frames.images[j], frames.tokens[j], frames.state[j])
        if i >= 20:
            times.append(time.perf_counter() - started)
    times_ms = 1e3 * np.array(times)
    return {"chunk_p50_ms": float(np.percentile(times_ms, 50)), "chunk_p99_ms": float(np.percentile(times_ms, 99)),
            "chunks": chunks, "chunk_size": runner.chunk_size, "flow_steps": runner.checkpoint.config.flow_steps}


def bench_training(frames, steps: int) -> dict:
    import torch
    from forceband_retarget.tokens import TOKEN_DIM

    from forceband_policy.checkpoint import Policy
    from forceband_policy.configuration import PolicyConfig
    from forceband_policy.data import ChunkSampler, make_augmentation

    config = PolicyConfig(device="cpu")
    out = {}
    for threads in (1, 2):
        torch.set_num_threads(threads)
        torch.manual_seed(0)
        policy = Policy(config, frames.tokens.shape[1], TOKEN_DIM)
        policy.processor.fit(frames, config.chunk_size)
        optimizer = torch.optim.AdamW(policy.parameters(), lr=config.learning_rate)
        sampler = ChunkSampler(frames, config)
        augment = make_augmentation(config, torch.Generator().manual_seed(0))
        for step in range(steps + 3):
            if step == 3:
                started = time.perf_counter()
            loss, _ = policy(sampler.batch(step, config.batch_size), augment)
            optimizer.zero_grad()
            loss.backward()
            torch.nn.utils.clip_grad_norm_(policy.parameters(), config.grad_clip_norm)
            optimizer.step()
        rate = steps * config.batch_size / (time.perf_counter() - started)
        out[f"train_samples_per_s_{threads}_threads"] = float(rate)
        out[f"default_steps_minutes_{threads}_threads"] = float(config.steps * config.batch_size / rate / 60)
    return out


def bench_node(checkpoint, seconds: float) -> dict:
    import cv2
    import rclpy
    from diagnostic_msgs.msg import DiagnosticArray
    from geometry_msgs.msg import PoseStamped
    from rclpy.executors import SingleThreadedExecutor
    from scipy.spatial.transform import Rotation
    from sensor_msgs.msg import CompressedImage

    from forceband_driver.ros_common import BackgroundSpinner
    from forceband_driver.schema import (TOPIC_CAMERA, TOPIC_DIAGNOSTICS, TOPIC_EE_ACTION,
                                         TOPIC_FORCE_CONTROLLER_STATE, TOPIC_GRIP_FORCE, TOPIC_GRIPPER_STATE,
                                         TOPIC_OBJECT_POSES, TOPIC_TCP_POSE)
    from forceband_msgs.msg import (EndEffectorAction, ForceControllerState, GripForce, GripperState, ObjectPose,
                                    ObjectPoses)

    process = subprocess.Popen([str(VENV_BIN / "policy_node"), "--ros-args", "-p", f"checkpoint:={checkpoint}",
                                "-p", "diagnostics_period_s:=0.25"], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    rclpy.init()
    node = rclpy.create_node("bench_policy_robot")
    latencies, actions = {}, []
    frame = np.full((240, 320, 3), 110, np.uint8)
    cv2.rectangle(frame, (150, 100), (170, 140), (200, 40, 40), -1)
    jpeg = cv2.imencode(".jpg", frame)[1].tobytes()
    quaternion = Rotation.from_matrix(np.diag([1.0, -1.0, -1.0])).as_quat()

    def on_diagnostics(msg):
        for status in msg.status:
            values = {kv.key: kv.value for kv in status.values}
            if status.name.startswith("policy_node") and values.get("replan_latency_ms"):
                latencies[int(values["chunks"])] = float(values["replan_latency_ms"])

    node.create_subscription(DiagnosticArray, TOPIC_DIAGNOSTICS, on_diagnostics, 100)
    node.create_subscription(EndEffectorAction, TOPIC_EE_ACTION, lambda msg: actions.append(time.monotonic()), 1000)
    publishers = {topic: node.create_publisher(kind, topic, 10) for topic, kind in (
        (TOPIC_CAMERA, CompressedImage), (TOPIC_TCP_POSE, PoseStamped), (TOPIC_GRIPPER_STATE, GripperState),
        (TOPIC_GRIP_FORCE, GripForce), (TOPIC_OBJECT_POSES, ObjectPoses),
        (TOPIC_FORCE_CONTROLLER_STATE, ForceControllerState))}

    def pose(target, position, q=(0.0, 0.0, 0.0, 1.0)):
        target.position.x, target.position.y, target.position.z = position
        target.orientation.x, target.orientation.y, target.orientation.z, target.orientation.w = (float(v) for v in q)
        return target

    def publish():
        publishers[TOPIC_CAMERA].publish(CompressedImage(format="jpeg", data=jpeg))
        tcp = PoseStamped()
        tcp.header.frame_id = "base"
        pose(tcp.pose, (0.45, 0.0, 0.2), quaternion)
        publishers[TOPIC_TCP_POSE].publish(tcp)
        publishers[TOPIC_GRIPPER_STATE].publish(GripperState(activated=True, aperture_mm=85.0))
        publishers[TOPIC_GRIP_FORCE].publish(GripForce(grip_force_n=0.0))
        poses = ObjectPoses(objects=[ObjectPose(name="ketchup", pose=pose(ObjectPose().pose, (0.45, 0.1, 0.0)),
                                                confidence=1.0),
                                     ObjectPose(name="target", pose=pose(ObjectPose().pose, (0.45, -0.15, 0.0)),
                                                confidence=1.0)])
        poses.header.frame_id = "scene"
        publishers[TOPIC_OBJECT_POSES].publish(poses)
        publishers[TOPIC_FORCE_CONTROLLER_STATE].publish(ForceControllerState(policy_paused=False))

    node.create_timer(1.0 / 30.0, publish)
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    spinner = BackgroundSpinner(executor)
    try:
        deadline = time.monotonic() + 30.0
        while not latencies and time.monotonic() < deadline and process.poll() is None:
            time.sleep(0.1)
        if not latencies:
            raise RuntimeError(f"policy_node produced no chunk: {process.stderr.read().decode()[-2000:]}")
        start, first = time.monotonic(), len(actions)
        time.sleep(seconds)
        rate = (len(actions) - first) / (time.monotonic() - start)
    finally:
        spinner.stop()
        node.destroy_node()
        rclpy.shutdown()
        process.terminate()
        process.wait(timeout=10)
    values = np.array([v for k, v in sorted(latencies.items()) if k > 1])   # the first chunk includes warm-up
    return {"node_replan_p50_ms": float(np.percentile(values, 50)),
            "node_replan_p99_ms": float(np.percentile(values, 99)),
            "node_replans": int(len(values)), "node_action_rate_hz": float(rate)}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--only", nargs="*", choices=("chunk", "train", "node"), help="run only these parts")
    parser.add_argument("--checkpoint", help="benchmark this checkpoint instead of an untrained default-size one")
    parser.add_argument("--chunks", type=int, default=300, help="chunks timed (default 300)")
    parser.add_argument("--train-steps", type=int, default=20, help="training steps timed per thread count")
    parser.add_argument("--seconds", type=float, default=30.0, help="node run (default 30 s)")
    args = parser.parse_args()
    parts = args.only or ("chunk", "train", "node")
    frames = synthetic_frames()
    results = {"load_average_before": os.getloadavg()[0]}
    with tempfile.TemporaryDirectory() as scratch:
        checkpoint = args.checkpoint or default_checkpoint(pathlib.Path(scratch) / "default.pt", frames)
        if "chunk" in parts:
            results.update(bench_chunk(checkpoint, frames, args.chunks))
        if "train" in parts:
            results.update(bench_training(frames, args.train_steps))
        if "node" in parts:
            results.update(bench_node(checkpoint, args.seconds))
    results["load_average_after"] = os.getloadavg()[0]
    for key, value in results.items():
        print(f"{key:36s} {value:.2f}" if isinstance(value, float) else f"{key:36s} {value}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
