"""PolicyRunner never returns a non-finite action; ChunkExecutor's receding horizon on policy time."""
import numpy as np
import pytest
import torch

from forceband_retarget.episodes import EpisodeSet
from forceband_retarget.rotations import from_r6d

from forceband_policy import checkpoint
from forceband_policy.configuration import GRASP
from forceband_policy.data import Frames
from forceband_policy.runtime import ChunkExecutor, PolicyError, PolicyRunner
from forceband_policy.train import train


@pytest.fixture(scope="module")
def trained(episode_set_path, toy, tmp_path_factory):
    from forceband_retarget.tokens import TOKEN_LAYOUT

    frames = Frames.from_episode_set(EpisodeSet(episode_set_path))
    path = tmp_path_factory.mktemp("runtime") / "force.pt"
    train(frames, toy.tiny_config(steps=5), path, toy.FPS, TOKEN_LAYOUT, quiet=True)
    return path, frames


def _observation(frames, index=5):
    return frames.images[index].copy(), frames.tokens[index].copy(), frames.state[index].copy()


def _rotation_is_orthonormal(actions):
    rotation = from_r6d(actions[..., 3:9])
    np.testing.assert_allclose(np.concatenate([rotation[..., 0], rotation[..., 1]], axis=-1), actions[..., 3:9],
                               atol=1e-9)


def test_runner_gives_finite_chunks_and_refuses_bad_input(trained):
    path, frames = trained
    runner = PolicyRunner(path, variant="force")
    assert (runner.variant, runner.fps, runner.chunk_size, runner.n_action_steps, runner.objects) == (
        "force", 10, 8, 4, ["ketchup"])
    chunk = runner.predict_chunk(*_observation(frames))
    assert chunk.shape == (8, 11) and chunk.dtype == np.float64 and np.isfinite(chunk).all()
    _rotation_is_orthonormal(chunk)
    assert ((chunk[:, GRASP] >= 0) & (chunk[:, GRASP] <= 1)).all() and (chunk[:, 10] >= 0).all()
    for poison in ("tokens", "state"):
        image, tokens, state = _observation(frames)
        (tokens if poison == "tokens" else state)[0] = np.nan
        with pytest.raises(PolicyError, match=f"{poison} holds NaN"):
            runner.predict_chunk(image, tokens, state)
    image, tokens, state = _observation(frames)
    with pytest.raises(PolicyError, match="image must have shape"):
        runner.predict_chunk(image[:48], tokens, state)
    with pytest.raises(PolicyError, match="image must be uint8"):
        runner.predict_chunk(image.astype(np.float32), tokens, state)
    with pytest.raises(PolicyError, match="tokens must have shape"):
        runner.predict_chunk(image, tokens[:2], state)
    for scale in (1e3, 1e30):                    # absurd but finite input: a finite chunk or PolicyError
        try:
            assert np.isfinite(runner.predict_chunk(image, tokens * scale, state * scale)).all()
        except PolicyError as error:
            assert "non-finite" in str(error) or "rotation" in str(error)


def test_runner_refuses_a_network_that_outputs_nan(trained, tmp_path):
    path, frames = trained
    loaded = checkpoint.load(path)
    with torch.no_grad():
        loaded.policy.network.correction_head.bias[0] = float("nan")
    runner = PolicyRunner(loaded)
    with pytest.raises(PolicyError, match="non-finite"):
        runner.predict_chunk(*_observation(frames))


def _chunk(start, fps=10.0, steps=8, grasp=None):
    """A chunk moving along x at 0.1 m per step from `start` (x of the first step)."""
    chunk = np.zeros((steps, 11))
    chunk[:, 0] = start + 0.1 * np.arange(steps)
    chunk[:, 3:9] = [1, 0, 0, 0, 1, 0]
    chunk[:, GRASP] = 1.0 if grasp is None else grasp
    return chunk


def test_executor_replans_every_n_steps_on_policy_time_and_interpolates():
    executor = ChunkExecutor(fps=10, chunk_size=8, n_action_steps=4)
    state = _chunk(-0.1)[0]
    assert executor.needs_chunk(0.0)
    executor.add_chunk(_chunk(0.0), 0.0, state)
    assert executor.action_at(0.0)[0] == pytest.approx(-0.1)        # starts where the arm is
    assert executor.action_at(0.1)[0] == pytest.approx(0.0)         # step 0 is the next frame
    assert executor.action_at(0.25)[0] == pytest.approx(0.15)       # between steps 1 and 2
    assert executor.action_at(5.0)[0] == pytest.approx(0.7)         # past the chunk: holds its last step
    assert not executor.needs_chunk(0.39) and executor.needs_chunk(0.4)
    before = executor.action_at(0.4)
    executor.add_chunk(_chunk(2.0), 0.4)                            # a very different plan
    np.testing.assert_allclose(executor.action_at(0.4), before)     # no jump at re-planning
    assert executor.action_at(0.5)[0] == pytest.approx(2.0)
    assert executor.needs_chunk(0.8) and not executor.needs_chunk(0.79)


def test_executor_step_asks_the_runner_and_binary_grasp_is_not_interpolated(trained):
    path, frames = trained
    runner = PolicyRunner(path)
    executor = ChunkExecutor(runner)
    calls = []

    def observe():
        calls.append(1)
        return _observation(frames)

    actions = [executor.step(t, observe) for t in np.arange(0.0, 1.2, 0.008)]   # 125 Hz for 1.2 s
    assert len(calls) == 3                       # at 0, 0.4 and 0.8 s (n = 4 steps at 10 fps)
    assert np.isfinite(actions).all()
    _rotation_is_orthonormal(np.array(actions))

    binary = ChunkExecutor(fps=10, chunk_size=8, n_action_steps=4, binary_grasp=True)
    binary.add_chunk(_chunk(0.0, grasp=np.array([1, 1, 0, 0, 0, 0, 0, 0.0])), 0.0)
    assert {binary.action_at(t)[GRASP] for t in np.arange(0.0, 0.8, 0.01)} == {0.0, 1.0}


def test_temporal_ensembling_averages_the_chunks_that_cover_a_time():
    executor = ChunkExecutor(fps=10, chunk_size=8, n_action_steps=4, temporal_ensemble_coeff=0.0)
    executor.add_chunk(_chunk(0.0), 0.0)
    executor.add_chunk(_chunk(1.0), 0.4)
    newest_only = ChunkExecutor(fps=10, chunk_size=8, n_action_steps=4)
    newest_only.add_chunk(_chunk(1.0), 0.4, _chunk(1.0)[0])
    first = executor._interpolate(*executor._chunks[0], 0.6)[0]
    assert executor.action_at(0.6)[0] == pytest.approx((first + newest_only.action_at(0.6)[0]) / 2)
