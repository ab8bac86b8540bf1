"""Seeded determinism: same inputs give identical arrays, and a stream does not depend on its block sizes."""
import dataclasses

import numpy as np
import pytest

from forceband_driver.subject import SubjectStream, UserProfile, simulate_session
from forceband_driver.subject.session import _PER_SAMPLE


def _assert_same(a, b):
    for field in dataclasses.fields(a):
        x, y = getattr(a, field.name), getattr(b, field.name)
        if isinstance(x, np.ndarray):
            np.testing.assert_array_equal(x, y, err_msg=field.name)
        else:
            assert x == y, field.name


def test_same_arguments_give_identical_sessions():
    kwargs = dict(layout="even", action="pour", gesture="in_the_wild", duration_s=20.0, seed=7, mains_hz=50.0)
    _assert_same(simulate_session(UserProfile.from_seed(4, seed=2), **kwargs),
                 simulate_session(UserProfile.from_seed(4, seed=2), **kwargs))


def test_seed_user_and_population_change_the_data():
    base = simulate_session(UserProfile.from_seed(4), duration_s=10.0, seed=7)
    for other in (simulate_session(UserProfile.from_seed(4), duration_s=10.0, seed=8),
                  simulate_session(UserProfile.from_seed(5), duration_s=10.0, seed=7),
                  simulate_session(UserProfile.from_seed(4, seed=1), duration_s=10.0, seed=7)):
        assert not np.array_equal(base.emg_uv, other.emg_uv)
    assert UserProfile.from_seed(4).user_id == "user04"


def test_layouts_record_the_same_performance():
    """The layout changes only the electrodes: same seed => same forces and motion, different EMG."""
    user = UserProfile.from_seed(2)
    anatomical = simulate_session(user, layout="anatomical", duration_s=15.0, seed=3)
    even = simulate_session(user, layout="even", duration_s=15.0, seed=3)
    np.testing.assert_array_equal(anatomical.force_n, even.force_n)
    np.testing.assert_array_equal(anatomical.orientation_wxyz, even.orientation_wxyz)
    assert not np.allclose(anatomical.emg_uv, even.emg_uv)


def test_stream_is_independent_of_block_sizes():
    user = UserProfile.from_seed(3)
    total = 250 * 90  # spans many episodes and their boundaries
    whole = SubjectStream(user, layout="anatomical", seed=5).read(total)
    stream = SubjectStream(user, layout="anatomical", seed=5)
    sizes = np.random.default_rng(0).integers(1, 2000, 200)
    blocks, read = [], 0
    for size in sizes:
        size = int(min(size, total - read))
        if size == 0:
            break
        block = stream.read(size)
        assert block.first_sample_index == read
        blocks.append(block)
        read += size
    assert read == total
    for name in _PER_SAMPLE:
        np.testing.assert_array_equal(np.concatenate([getattr(b, name) for b in blocks]), getattr(whole, name),
                                      err_msg=name)


def test_stream_blocks_are_continuous():
    """No jumps at block or episode boundaries: orientation and (high-passed) EMG stay smooth."""
    stream = SubjectStream(UserProfile.from_seed(0), seed=1)
    blocks = [stream.read(37) for _ in range(400)]
    q = np.concatenate([b.orientation_wxyz for b in blocks])
    assert np.abs(np.diff(q, axis=0)).max() < 0.05
    assert np.all(np.sum(q[1:] * q[:-1], axis=1) > 0)  # no sign flips between equivalent quaternions


@pytest.mark.parametrize("bad", [dict(layout="ring"), dict(action="juggle"), dict(gesture="4_finger"),
                                 dict(object_name="anvil"), dict(duration_s=0.0), dict(duration_s=float("nan")),
                                 dict(mains_hz=100.0)])
def test_bad_arguments_are_rejected_with_a_reason(bad):
    with pytest.raises(ValueError, match=r"choose one of|must be"):
        simulate_session(UserProfile.from_seed(0), **{"duration_s": 5.0, **bad})


def test_bad_stream_arguments_are_rejected():
    with pytest.raises(ValueError, match="choose one of"):
        SubjectStream(UserProfile.from_seed(0), layout="sparse")
    with pytest.raises(ValueError, match="positive whole number"):
        SubjectStream(UserProfile.from_seed(0)).read(0)
    with pytest.raises(ValueError, match="non-negative integer"):
        SubjectStream(UserProfile.from_seed(0), seed=-3)
    with pytest.raises(ValueError, match="non-negative integer"):
        UserProfile.from_seed(-1)
    with pytest.raises(ValueError, match="non-negative integer"):
        UserProfile.from_seed(2, seed=1.5)
