"""Shared, cached synthetic recordings for the subject tests (each is generated once per test run)."""
import functools

import pytest

from forceband_driver.subject import SubjectStream, UserProfile, simulate_session


@functools.lru_cache(maxsize=None)
def _session(user_index, kwargs):
    return simulate_session(UserProfile.from_seed(user_index), **dict(kwargs))


@functools.lru_cache(maxsize=None)
def _stream(user_index, seed, minutes, layout):
    return SubjectStream(UserProfile.from_seed(user_index), layout=layout, seed=seed).read(int(minutes * 60 * 250))


@pytest.fixture(scope="session")
def session():
    """session(user_index, **simulate_session kwargs) -> SessionSignals, cached."""
    return lambda user_index=1, **kwargs: _session(user_index, tuple(sorted(kwargs.items())))


@pytest.fixture(scope="session")
def stream():
    """stream(user_index, seed, minutes, layout="anatomical") -> SessionSignals of the stream's start, cached."""
    return lambda user_index, seed, minutes, layout="anatomical": _stream(user_index, seed, minutes, layout)
