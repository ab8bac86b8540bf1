"""Scripted fingertip forces: gestures use the right fingers, prevalence like the paper, weight matters."""
import numpy as np
import pytest

from forceband_driver.schema import CONTACT_THRESHOLD_N, FINGERS, SAMPLE_RATE_HZ
from forceband_driver.subject import ACTIONS, GESTURES, OBJECTS, SubjectStream, UserProfile
from forceband_driver.subject.constants import ACTION_OBJECTS
from forceband_driver.subject.session import next_activity

FI = {name: i for i, name in enumerate(FINGERS)}


def _contact(force):
    return force > CONTACT_THRESHOLD_N


@pytest.mark.parametrize("action", list(ACTIONS))
def test_gesture_types_use_their_fingers(session, action):
    used = {"2_finger": ("thumb", "index"), "3_finger": ("thumb", "index", "middle"), "5_finger": FINGERS}
    for gesture, fingers in used.items():
        s = session(action=action, gesture=gesture, duration_s=40.0, seed=1)
        for finger in FINGERS:
            touched = _contact(s.force_n[:, FI[finger]]).mean()
            if finger in fingers:
                assert touched > 0.05, (gesture, finger, touched)
            else:
                assert s.force_n[:, FI[finger]].max() == 0.0, (gesture, finger)


def test_in_the_wild_is_varied(session):
    """Free-form interaction: varying finger sets, including single-finger presses without the thumb."""
    s = session(action="pick_and_place", gesture="in_the_wild", duration_s=300.0, seed=2)
    contact = _contact(s.force_n)
    patterns = {tuple(row) for row in contact[contact.any(1)]}
    assert len(patterns) >= 6
    assert (contact[:, 1:].any(1) & ~contact[:, 0]).mean() > 0.005  # fingers touching without the thumb


def test_forces_are_realistic(stream):
    s = stream(0, 0, 10)
    assert (s.force_n >= 0).all()
    assert 12.0 < s.force_n.max() < 30.0  # peaks of manipulation, up to ~20 N squeezes
    thumb = s.force_n[:, 0]
    onsets = np.flatnonzero(np.diff(_contact(thumb).astype(int)) == 1)
    assert len(onsets) > 60  # many separate contacts in 10 minutes, with rests between
    rise = np.diff(thumb).max() * SAMPLE_RATE_HZ
    assert rise < 400.0  # N/s: smooth ramps, no steps


def test_contact_prevalence_falls_from_thumb_to_pinky(stream):
    """Paper section 5.2: positive prevalence from ~45 % (thumb) down to ~7 % (pinky)."""
    prevalence = np.mean([_contact(stream(user, user, 10).force_n).mean(0) for user in (0, 1, 2)], axis=0)
    assert np.all(np.diff(prevalence) < 0), prevalence
    assert 0.3 < prevalence[0] < 0.6 and 0.02 < prevalence[4] < 0.12, prevalence


def test_activities_follow_the_paper_mix():
    """The free-running subject draws actions and gestures with the ACTIONS / GESTURES weights."""
    rng = np.random.default_rng(0)
    drawn = [next_activity(rng) for _ in range(20000)]
    for column, mix in ((0, ACTIONS), (1, GESTURES)):
        labels = [d[column] for d in drawn]
        share = {name: labels.count(name) / len(labels) for name in mix}
        assert all(abs(share[name] - weight) < 0.015 for name, weight in mix.items()), share
    assert all(d[2] in ACTION_OBJECTS[d[0]] for d in drawn)


def test_stream_log_names_its_episodes():
    """SubjectStream.episodes logs what it performs; each block is labelled with its first episode."""
    reader = SubjectStream(UserProfile.from_seed(0), seed=9)
    block = reader.read(int(5 * 60 * SAMPLE_RATE_HZ))
    starts = [e[0] for e in reader.episodes]
    assert starts[0] == 0 and np.all(np.diff(starts) > 0) and len(starts) > 20
    assert len({e[1] for e in reader.episodes}) >= 3 and len({e[2] for e in reader.episodes}) >= 3
    assert (block.action, block.gesture, block.object_name) == reader.episodes[0][1:]
    later = reader.read(10)
    current = [e for e in reader.episodes if e[0] <= later.first_sample_index][-1]
    assert (later.action, later.gesture, later.object_name) == current[1:]


def test_heavier_objects_are_gripped_harder(session):
    """Grip-load coupling: holding force scales with weight (slip limit x safety margin)."""
    def hold_force(object_name):
        s = session(action="pick_and_place", gesture="2_finger", object_name=object_name, duration_s=120.0, seed=3)
        thumb = s.force_n[:, 0]
        return np.median(thumb[s.object_held > 0.5])

    light, heavy = hold_force("chips"), hold_force("mustard")
    assert OBJECTS["mustard"] > 10 * OBJECTS["chips"]
    assert heavy > light + 3.0, (light, heavy)


def test_object_moves_only_while_held(session):
    """The object is carried while held and stays where it was put down, across repetitions too."""
    s = session(action="pick_and_place", gesture="5_finger", duration_s=60.0, seed=4)
    moving = np.linalg.norm(np.diff(s.object_position_m[:, :2], axis=0), axis=1) > 1e-6
    assert moving.any()
    assert (s.object_held[1:][moving] > 0.5).all()
    assert (s.force_n[:, 0][s.object_held > 0.5] > 0.3).mean() > 0.95  # held objects are gripped
