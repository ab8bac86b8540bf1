"""Learned policies closed-loop in the simulator: a briefly trained tiny checkpoint drives the world through
sim_eval (camera view, tokens, ChunkExecutor, the variant's executor), never executes a non-finite action, films
its rollout, and `forceband sim-eval --policy` reports it beside the oracle rows."""
import json
import subprocess
import sys

import av
import numpy as np
import pytest
import torch

from forceband_policy import checkpoint as checkpoint_io
from forceband_policy.configuration import PolicyConfig
from forceband_policy.data import Frames
from forceband_policy.train import train
from forceband_retarget.episodes import Episode, EpisodeSet, EpisodeWriter
from forceband_retarget.tokens import TOKEN_LAYOUT
from forceband_ur5.controller import ControllerConfig
from forceband_ur5.policy_driver import PolicyDriver
from forceband_ur5.sim_eval import CONTROL_RATE_HZ, PlanDriver, Row, make_world, rollout, run_row_trial
from forceband_ur5.world.camera import SimCamera

FPS = 10
CLI = [sys.executable, "-m", "forceband_driver.forceband_cli"]


def _oracle_episode(camera, object_name: str, seed: int) -> Episode:
    """The scripted force plan filmed at FPS: what a perfect demonstrator would give the policy."""
    world = make_world(object_name, seed)
    observations = []
    every = int(CONTROL_RATE_HZ / FPS)
    steps = []

    def film(world, action, tau):
        steps.append(1)
        if len(steps) % every == 0:
            observations.append(camera.observe(world, world.gripper.force_n))

    rollout(world, PlanDriver("force", world), "force", "oracle", seed, keep_trace=False, on_step=film)
    state = np.array([o.state for o in observations], np.float32)
    return Episode(images=np.array([o.image for o in observations]), tokens=np.array([o.tokens for o in observations]),
                   state=state, action=np.vstack([state[1:], state[-1:]]),
                   force_window=np.repeat(state[:, 10:11], 25, axis=1), valid=np.ones(len(state), bool),
                   task=f"pick, squeeze and place the {object_name}", metadata={"object": object_name, "user": "oracle"})


@pytest.fixture(scope="module")
def tiny_checkpoint(tmp_path_factory):
    folder = tmp_path_factory.mktemp("sim_policy")
    camera = SimCamera()
    with EpisodeWriter(folder / "episodes", fps=FPS, token_layout=TOKEN_LAYOUT, scene={}) as writer:
        for seed in range(2):
            writer.add(_oracle_episode(camera, "ketchup", seed))
    config = PolicyConfig(chunk_size=8, n_action_steps=4, history_steps=4, cnn_channels=[8, 16], d_model=32, heads=2,
                          context_layers=0, decoder_layers=1, feedforward=64, dropout=0.0, batch_size=16, steps=10,
                          warmup_steps=2, log_every=5, checkpoint_every=10, threads=1, device="cpu", flow_steps=2)
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        path = folder / "force.pt"
        train(Frames.from_episode_set(EpisodeSet(folder / "episodes")), config, path, FPS, TOKEN_LAYOUT, quiet=True)
    finally:
        torch.set_num_threads(threads)
    return path


def test_a_learned_policy_runs_closed_loop_films_and_never_executes_a_non_finite_action(tiny_checkpoint, tmp_path):
    video = tmp_path / "ketchup.mp4"
    result = run_row_trial(Row("tiny", "force", checkpoint=str(tiny_checkpoint)), "ketchup", 11, ControllerConfig(),
                           keep_trace=True, video_path=video)
    assert result.non_finite_actions == 0 and result.policy_errors == []
    assert result.chunks >= 10, "re-planned every n_action_steps of policy time"
    targets = np.asarray(result.trace["target_n"])
    assert np.isfinite(targets).all() and np.isfinite(result.trace["aperture_mm"]).all()
    with av.open(str(video)) as container:
        frames = [frame.to_ndarray(format="rgb24") for frame in container.decode(video=0)]
    assert len(frames) >= 50 and frames[0].shape[0] >= 200 and frames[0].std() > 10


def test_a_policy_that_outputs_nan_is_held_never_executed(tiny_checkpoint, tmp_path):
    loaded = checkpoint_io.load(tiny_checkpoint)
    with torch.no_grad():
        for parameter in loaded.policy.parameters():
            parameter.fill_(float("nan"))
    broken = tmp_path / "broken.pt"
    checkpoint_io.save(broken, loaded)
    world = make_world("ketchup", 4)
    start = world.tcp.position.copy()
    targets = []
    driver = PolicyDriver(broken, world, seed=4, duration_s=2.0)
    result = rollout(world, driver, "force", "broken", 4, on_step=lambda w, a, t: targets.append(w.tcp.target.copy()))
    assert driver.policy_errors and "non-finite" in driver.policy_errors[0]
    assert np.isfinite(targets).all()
    np.testing.assert_allclose(world.tcp.position, start, atol=1e-6)
    assert not result.pick_place_success and world.gripper.aperture_mm > 80.0


def test_chunks_are_ensembled_or_the_newest_executed_alone(tiny_checkpoint):
    def targets(coefficient):
        world = make_world("face_wash", 6)
        driver = PolicyDriver(tiny_checkpoint, world, seed=6, duration_s=3.0, temporal_ensemble_coeff=coefficient)
        trace = []
        rollout(world, driver, "force", "tiny", 6, keep_trace=False,
                on_step=lambda w, a, t: trace.append((driver.chunks, *a.position_m)))
        return np.array(trace)

    ensembled, newest = targets(0.01), targets(None)
    common = min(len(ensembled), len(newest))
    ensembled, newest = ensembled[:common], newest[:common]
    first_chunk = (ensembled[:, 0] == 1) & (newest[:, 0] == 1)
    np.testing.assert_allclose(ensembled[first_chunk], newest[first_chunk], atol=1e-9,
                               err_msg="one chunk so far: nothing to average")
    later = (ensembled[:, 0] >= 2) & (newest[:, 0] >= 2)
    assert later.any() and np.abs(ensembled[later, 1:] - newest[later, 1:]).max() > 1e-4, \
        "two chunks cover the time after the first re-plan"


def test_sim_eval_command_puts_learned_rows_beside_the_oracle(tiny_checkpoint, tmp_path):
    completed = subprocess.run(CLI + ["sim-eval", "--policy", f"tiny force={tiny_checkpoint}", "--controller", "force",
                                      "--objects", "ketchup", "--trials", "1", "--out", str(tmp_path), "--quiet"],
                               capture_output=True, text=True, timeout=300)
    assert completed.returncode == 0, completed.stderr[-2000:]
    assert "oracle force" in completed.stdout and "tiny force" in completed.stdout
    report = json.loads((tmp_path / "sim_eval.json").read_text())
    assert set(report["table"]) == {"oracle force", "tiny force"}
    assert report["table"]["tiny force"]["ketchup"]["non_finite_actions"] == 0
    assert [row["temporal_ensemble_coeff"] for row in report["rows"]] == [None, None], \
        "the newest chunk alone by default, as policy_node"
    assert (tmp_path / "videos" / "tiny force_ketchup.mp4").stat().st_size > 10_000
    assert "| tiny force |" in (tmp_path / "sim_eval.md").read_text()


def test_sim_eval_refuses_a_missing_checkpoint(tmp_path):
    completed = subprocess.run(CLI + ["sim-eval", "--policy", str(tmp_path / "none.pt"), "--objects", "ketchup",
                                      "--trials", "1", "--out", str(tmp_path), "--quiet"],
                               capture_output=True, text=True, timeout=120)
    assert completed.returncode == 2
    assert "no checkpoint at" in completed.stderr and "Traceback" not in completed.stderr


def test_robot_sim_runs_the_node_graph_on_a_learned_policy(tiny_checkpoint):
    """policy_node, sim_scene_node, the force controller, gripper_node on the URCap emulator and arm_node as one
    graph, for the policy's whole time budget."""
    completed = subprocess.run(CLI + ["robot-sim", "--policy", str(tiny_checkpoint), "--object", "ketchup",
                                      "--timeout", "90"], capture_output=True, text=True, timeout=150)
    assert completed.returncode == 0, completed.stdout[-2000:] + completed.stderr[-2000:]
    assert "Traceback" not in completed.stderr, completed.stderr[completed.stderr.find("Traceback") - 300:][:4000]
    states = [line.split() for line in completed.stdout.splitlines() if line.startswith("t=")]
    faults = sum(1 for fields in states if "FAULT" in fields)
    assert faults <= 0.1 * len(states), "the fingertip force kept up (a gap > 0.1 s on a loaded machine is a " \
        "brief FAULT, not a broken stream): " + completed.stdout[-3000:]
    times = [float(line.split("s", 1)[0][2:]) for line in completed.stdout.splitlines() if line.startswith("t=")]
    assert times and times[-1] >= 10.0, "policy time ran to the budget (12 s) while the graph was printed"
    frames = int(completed.stdout.split("camera frames published: ")[1].split(";")[0])
    assert frames >= 0.8 * 10 * 12, "sim_scene_node kept publishing the camera at 10 Hz"
