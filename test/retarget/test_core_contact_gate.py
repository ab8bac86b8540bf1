"""The contact gate without ROS: where a grip-force label can be a touch, on a yawed Table-2 object's box."""
import numpy as np
from scipy.spatial.transform import Rotation

from forceband_retarget.pipeline import contact_gate, object_box_m


def _pose(x, y, yaw):
    pose = np.eye(4)
    pose[:3, :3] = Rotation.from_euler("z", yaw).as_matrix()
    pose[:3, 3] = (x, y, 0.0)
    return pose


def test_the_gate_opens_only_where_the_pads_straddle_the_object():
    width, depth, height = object_box_m("ketchup")
    pose = _pose(0.45, -0.1, np.pi / 3)
    across = pose[:3, 0]                          # the object's width axis (the jaws' closing axis at the grasp)
    along = pose[:3, 1]
    centre = pose[:3, 3]
    pinch = np.array([
        centre + [0.0, 0.0, 0.06],                                  # the grasp: between the faces
        centre + [0.0, 0.0, height - 0.005],                        # just below the top, pads on the faces
        centre + [0.0, 0.0, height + 0.03],                         # descending, still above the top
        centre + (width / 2 + 0.015) * across + [0.0, 0.0, 0.06],   # 15 mm off a face
        centre + (width / 2 + 0.04) * across + [0.0, 0.0, 0.06],    # 40 mm off a face
        centre + (depth / 2 + 0.04) * along + [0.0, 0.0, 0.06],     # 40 mm off the other faces
        centre + [0.2, 0.2, 0.2],                                   # reaching from the start pose
        [np.nan, np.nan, np.nan],                                   # hand lost: undecided, the label stays
    ])
    poses = np.repeat(pose[None], len(pinch), axis=0)
    gate = contact_gate(pinch, "ketchup", poses, 0.02)
    assert gate.tolist() == [True, True, False, True, False, False, False, True]

    # the finger gap: pads on the faces (the object's width, or less when squeezed) or a hand opened over it
    # before the grasp or after the release; an untracked gap leaves the pinch point to decide
    opening = 1000.0 * width + np.array([-3.0, 5.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0])
    with_gap = contact_gate(pinch, "ketchup", poses, 0.02, opening, 6.0)
    assert with_gap.tolist() == gate.tolist()
    opened = np.array([1000.0 * width + 7.0, np.nan, 1000.0 * width + 20.0])
    assert contact_gate(pinch[:3], "ketchup", poses[:3], 0.02, opened, 6.0).tolist() == [False, True, False]
    assert contact_gate(pinch[:3], "ketchup", poses[:3], 0.02, opened, None).tolist() == gate[:3].tolist()


def test_an_object_of_unknown_size_keeps_every_label():
    pinch = np.array([[1.0, 1.0, 1.0], [0.0, 0.0, 0.0]])
    assert object_box_m("a_lab_mug") is None
    assert contact_gate(pinch, "a_lab_mug", np.repeat(np.eye(4)[None], 2, axis=0), 0.02).all()
