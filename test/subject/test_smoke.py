"""The whole contract API runs and returns what common.md promises."""
import numpy as np

from forceband_driver.schema import ANATOMICAL_CHANNELS, FINGERS, SAMPLE_RATE_HZ
from forceband_driver.subject import (ACTIONS, GESTURES, LAYOUTS, OBJECTS, SessionSignals, SubjectStream,
                                      UserProfile, render_frame, simulate_session)


def test_contract_shapes_and_dtypes():
    user = UserProfile.from_seed(3, seed=0)
    assert user.user_id == "user03"
    s = simulate_session(user, layout="anatomical", action="pick_and_place", gesture="3_finger", duration_s=10.0,
                         seed=1)
    assert isinstance(s, SessionSignals)
    n = int(10.0 * SAMPLE_RATE_HZ)
    expected = {"emg_uv": (n, 8), "accel_mps2": (n, 3), "gyro_rads": (n, 3), "orientation_wxyz": (n, 4),
                "force_n": (n, len(FINGERS))}
    for name, shape in expected.items():
        array = getattr(s, name)
        assert array.shape == shape and array.dtype == np.float32, name
        assert np.isfinite(array).all(), name
    assert s.channel_names == ANATOMICAL_CHANNELS
    assert (s.force_n >= 0).all()
    assert s.object_name in OBJECTS and s.object_weight_kg == OBJECTS[s.object_name]
    assert (s.action, s.gesture, s.user_id, s.layout, s.seed, s.sample_rate) == (
        "pick_and_place", "3_finger", "user03", "anatomical", 1, SAMPLE_RATE_HZ)
    assert np.allclose(np.linalg.norm(s.orientation_wxyz, axis=1), 1.0, atol=1e-5)


def test_stream_and_frame():
    stream = SubjectStream(UserProfile.from_seed(1), layout="even", seed=0, mains_hz=50.0)
    block = stream.read(500)
    assert block.emg_uv.shape == (500, 8) and block.channel_names == LAYOUTS["even"]
    assert block.action in ACTIONS and block.gesture in GESTURES
    frame = render_frame(block, 250, width=320, height=240)
    assert frame.shape == (240, 320, 3) and frame.dtype == np.uint8
    assert frame.std() > 5  # a scene, not a blank image
