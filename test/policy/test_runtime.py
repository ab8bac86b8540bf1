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


def test_executor_remembers_the_state_observed_history_steps_earlier_on_policy_time():
    executor = ChunkExecutor(fps=10, chunk_size=8, n_action_steps=4, history_steps=8)
    states = {t: _chunk(10 * t)[0] for t in (0.0, 0.4, 0.8, 1.2)}
    assert executor.past_state(0.0) is None                          # nothing earlier: the runner uses the state
    for t, state in states.items():
        executor.add_chunk(_chunk(0.0), t, state)
    np.testing.assert_array_equal(executor.past_state(1.6), states[0.8])   # 0.8 s = 8 frames before 1.6 s
    np.testing.assert_array_equal(executor.past_state(1.5), states[0.4])   # the newest at least 0.8 s before
    executor.reset()
    assert executor.past_state(1.6) is None


def test_runner_takes_the_earlier_state_and_refuses_a_bad_one(trained):
    path, frames = trained
    runner = PolicyRunner(path)
    assert runner.history_steps == 4
    image, tokens, state = _observation(frames)
    np.testing.assert_array_equal(runner.predict_chunk(image, tokens, state, state),
                                  PolicyRunner(path).predict_chunk(image, tokens, state))
    moved = state.copy()
    moved[:3] -= 0.05
    assert not np.array_equal(runner.predict_chunk(image, tokens, state, moved),
                              PolicyRunner(path).predict_chunk(image, tokens, state))
    moved[2] = np.nan
    with pytest.raises(PolicyError, match="earlier state holds NaN"):
        runner.predict_chunk(image, tokens, state, moved)


def test_noise_scale_narrows_the_samples_to_one_deterministic_chunk_at_zero(trained):
    path, frames = trained
    observation = _observation(frames)

    def spread(noise_scale):
        chunks = [PolicyRunner(path, seed=seed, noise_scale=noise_scale).predict_chunk(*observation)
                  for seed in range(4)]
        return float(np.std(chunks, axis=0).mean())

    full, half, none = spread(1.0), spread(0.5), spread(0.0)
    assert full > 0 and half < 0.8 * full and none == 0.0
    runner = PolicyRunner(path, seed=1)
    runner.noise_scale = 0.0
    np.testing.assert_array_equal(runner.predict_chunk(*observation),
                                  PolicyRunner(path, seed=2, noise_scale=0.0).predict_chunk(*observation))
    for bad in (-0.1, float("nan"), float("inf")):
        with pytest.raises(ValueError, match="noise_scale must be a finite number >= 0"):
            PolicyRunner(path, noise_scale=bad)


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
