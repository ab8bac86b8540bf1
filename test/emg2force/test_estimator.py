import dataclasses

import numpy as np
import pytest

from forceband_driver.schema import SAMPLE_RATE_HZ
from forceband_emg2force import checkpoint
from forceband_emg2force.checkpoint import CheckpointError
from forceband_emg2force.data import prepare
from forceband_emg2force.estimator import (InferenceBudget, OverlapBlender, StreamingEstimator, blend_weights,
                                           predict_recording)


@pytest.fixture(scope="module")
def model(tiny_checkpoint):
    return checkpoint.load(tiny_checkpoint)


@pytest.fixture(scope="module")
def longest(tiny_recordings):
    return max(tiny_recordings, key=lambda r: r.num_samples)


@pytest.fixture(scope="module")
def prepared(model, longest):
    assert longest.num_samples >= 3700
    return prepare([longest], model.preprocessor)[0]


def test_hann_blend_weights_sum_to_a_constant_at_half_overlap():
    weights = blend_weights(1250)
    np.testing.assert_allclose(weights[:625] + weights[625:], 1.0, atol=1e-3)
    assert weights.min() > 0


@pytest.mark.parametrize("length", [600, 1250, 3001])
def test_every_sample_gets_a_force(model, prepared, length):
    forces = predict_recording(model, prepared.x[:, :length])
    assert forces.shape == (5, length)
    assert np.all(np.isfinite(forces)) and np.all(forces >= 0)


@pytest.mark.parametrize("hop, batch_windows", [(500, 2), (833, 1), (1250, 3)])
def test_streamed_blending_equals_one_pass(model, prepared, hop, batch_windows):
    """Any hop, batch size and block split: the last window, aligned with the end of the stream, may
    reach back before samples already finalised, so those must not have been emitted yet."""
    x = prepared.x[:, :3700]
    one_pass = predict_recording(model, x, hop=hop)
    assert one_pass.shape == (5, 3700)
    blender = OverlapBlender(model, hop=hop, batch_windows=batch_windows)
    rng = np.random.default_rng(0)
    edges = np.unique(np.r_[0, rng.integers(1, 3700, 25), 3700])
    parts = []
    for a, b in zip(edges[:-1], edges[1:]):
        parts += blender.push(x[:, a:b])
    parts += blender.finish()
    np.testing.assert_allclose(np.concatenate(parts, axis=1), one_pass, atol=1e-5)


def _feed(estimator, recording, start, stop, block=25, skip=(), skip_imu=()):
    period_ns = int(1e9 / SAMPLE_RATE_HZ)
    sent = []
    for first in range(start, stop, block):
        if first in skip:
            continue
        for i in range(first, first + block):
            if i not in skip_imu:
                estimator.add_imu(i * period_ns, recording.imu[:, i])
        estimator.add_emg(first, first * period_ns, SAMPLE_RATE_HZ, recording.channel_names,
                          recording.emg[:, first:first + block].T)
        sent.append(first)
    return sent


def test_live_window_matches_offline_preprocessing_and_stamps_match_blocks(model, longest, prepared):
    recording = longest
    estimator = StreamingEstimator(model)
    _feed(estimator, recording, 0, 1500)
    assert estimator.warmed_up
    estimator.estimate()
    sent = _feed(estimator, recording, 1500, 1600)
    blocks = estimator.estimate()
    assert [b.first_sample_index for b in blocks] == sent
    assert [b.stamp_ns for b in blocks] == [first * int(1e9 / SAMPLE_RATE_HZ) for first in sent]
    offline = model.predict(prepared.x[None, :, 1600 - 1250:1600])[0]
    np.testing.assert_allclose(np.concatenate([b.forces for b in blocks]), offline[:, -100:].T, atol=1e-4)


def test_gaps_are_counted_and_later_samples_keep_their_place(model, tiny_recordings):
    recording = tiny_recordings[0]
    estimator = StreamingEstimator(model)
    sent = _feed(estimator, recording, 0, 300, skip=(100, 125))
    blocks = estimator.estimate()
    assert estimator.gap_events == 1 and estimator.gap_samples == 50
    assert [b.first_sample_index for b in blocks] == sent
    assert all(b.forces.shape == (25, 5) for b in blocks)


def test_non_finite_input_is_dropped_as_if_it_never_arrived(model, tiny_recordings):
    """One NaN must not poison the filter state: its EMG block is dropped whole and its IMU sample
    skipped, and every later estimate equals that of a stream that simply lost them."""
    recording = tiny_recordings[0]
    emg, imu = recording.emg.copy(), recording.imu.copy()
    emg[3, 110] = np.nan
    imu[7, 210] = np.inf
    broken = StreamingEstimator(model)
    _feed(broken, dataclasses.replace(recording, emg=emg, imu=imu), 0, 1500)
    lossy = StreamingEstimator(model)
    sent = _feed(lossy, recording, 0, 1500, skip=(100,), skip_imu=(210,))
    got, expected = broken.estimate(), lossy.estimate()
    assert broken.non_finite_emg_blocks == 1 and broken.non_finite_imu_samples == 1
    assert broken.gap_events == 1 and broken.gap_samples == 25
    assert [b.first_sample_index for b in got] == [b.first_sample_index for b in expected]
    assert got[-1].first_sample_index == sent[-1]
    np.testing.assert_allclose(np.concatenate([b.forces for b in got]),
                               np.concatenate([b.forces for b in expected]), atol=1e-6)
    assert np.all(np.isfinite(got[-1].forces))


def test_a_stream_with_other_channels_is_refused(model, tiny_recordings):
    estimator = StreamingEstimator(model)
    with pytest.raises(CheckpointError, match="trained on 8 EMG channels"):
        estimator.add_emg(0, 0, SAMPLE_RATE_HZ, tuple(f"EVEN{i}" for i in range(1, 9)), np.zeros((10, 8)))


def test_inference_budget_lets_a_bunched_block_through_and_bounds_the_mean_rate():
    now = [0.0]
    budget = InferenceBudget(50.0, clock=lambda: now[0])
    assert budget.take() and budget.take(), "two blocks arriving together are both estimated at once"
    assert not budget.take(), "a third has to wait"
    now[0] += 0.0199999
    assert budget.take(), "a timer tick a hair before the period still gets its inference"
    assert not budget.take()

    def blocks_estimated(count):
        taken = 0
        for _ in range(count):  # a block every 10 ms
            now[0] += 0.01
            taken += budget.take()
        return taken

    assert abs(blocks_estimated(1000) - 500) <= 2, "blocks at twice the budget: half of them wait"
    budget.rate_hz = 100.0
    assert abs(blocks_estimated(1000) - 1000) <= 2, "a new rate applies at once"
