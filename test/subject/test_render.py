"""The egocentric frame follows the script: the hand moves, fingertips show contact."""
import numpy as np
import pytest

from forceband_driver.subject import render_frame


def test_frames_follow_the_hand(session):
    s = session(action="pick_and_place", gesture="5_finger", duration_s=20.0, seed=1)
    rest = int(np.argmax(s.hand_position_m[:, 0] == s.hand_position_m[:, 0].min()))
    grasp = int(np.argmax(s.force_n[:, 0]))
    a, b = render_frame(s, rest), render_frame(s, grasp)
    assert a.shape == (480, 640, 3) and a.dtype == np.uint8
    assert np.abs(a.astype(int) - b.astype(int)).mean() > 1.0
    contact_red = lambda f: ((f[..., 0] > 200) & (f[..., 1] < 80) & (f[..., 2] < 80)).sum()
    assert contact_red(b) > contact_red(render_frame(s, 0))


def test_bad_frame_requests_are_rejected(session):
    s = session(action="pick_and_place", gesture="5_finger", duration_s=20.0, seed=1)
    with pytest.raises(IndexError, match="outside"):
        render_frame(s, len(s))
    with pytest.raises(ValueError, match="at least"):
        render_frame(s, 0, width=10, height=10)
