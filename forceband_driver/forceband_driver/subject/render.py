"""A simple egocentric RGB frame of the scripted scene: table, object, hand and per-finger force bars.

Good enough as the default embedded video of emulated sessions: the hand's position, heading, roll and
aperture follow the script, the object moves while held, and fingertips turn red with contact force.
"""
import cv2
import numpy as np

from forceband_driver.schema import CONTACT_THRESHOLD_N, FINGERS
from forceband_driver.subject.constants import HAND_LENGTH_M, OBJECT_WIDTH_M

EYE_M = np.array([-0.08, 0.0, 0.62])
LOOK_AT_M = np.array([0.42, 0.0, 0.0])
"""The head-mounted camera sits above the body and looks forward-down onto the table."""

TABLE_M = ((0.1, -0.5), (1.0, 0.5))
OBJECT_HEIGHT_M = 0.12
FORCE_BAR_FULL_SCALE_N = 20.0
WALL_RGB, TABLE_RGB, SKIN_RGB, CONTACT_RGB = (70, 78, 90), (150, 118, 84), (228, 184, 152), (230, 40, 40)


def _camera(width, height):
    forward = LOOK_AT_M - EYE_M
    forward /= np.linalg.norm(forward)
    right = np.cross(forward, [0.0, 0.0, 1.0])
    right /= np.linalg.norm(right)
    up = np.cross(right, forward)
    focal = 0.75 * width

    def project(points):
        d = np.atleast_2d(points) - EYE_M
        depth = np.maximum(d @ forward, 1e-3)
        u = width / 2 + focal * (d @ right) / depth
        v = height / 2 - focal * (d @ up) / depth
        return np.stack([u, v], axis=1).round().astype(np.int32), focal / depth

    return project


def _object_colour(name):
    hue = sum(map(ord, name)) * 37 % 180
    rgb = cv2.cvtColor(np.uint8([[[hue, 200, 220]]]), cv2.COLOR_HSV2RGB)[0, 0]
    return tuple(int(c) for c in rgb)


def render_frame(signals, sample_index, width=640, height=480) -> np.ndarray:
    """The egocentric frame at sample_index of a SessionSignals: uint8 (height, width, 3) RGB."""
    n = len(signals.force_n)
    if not 0 <= sample_index < n:
        raise IndexError(f"sample_index {sample_index} outside the {n} samples of these signals")
    if width < 64 or height < 48:
        raise ValueError(f"frame must be at least 64x48 pixels, got {width}x{height}")
    i = int(sample_index)
    project = _camera(width, height)
    frame = np.empty((height, width, 3), np.uint8)
    frame[:] = WALL_RGB
    (x0, y0), (x1, y1) = TABLE_M
    table, _ = project(np.array([[x0, y0, 0], [x0, y1, 0], [x1, y1, 0], [x1, y0, 0]], float))
    cv2.fillPoly(frame, [table], TABLE_RGB)

    obj = signals.object_position_m[i].astype(float)
    half = 0.5 * OBJECT_HEIGHT_M
    base, top = obj - [0, 0, half], obj + [0, 0, half]
    base[2] = max(base[2], 0.0)
    (pb, pt), scale = project(np.stack([base, top]))
    obj_half_width = max(int(0.5 * OBJECT_WIDTH_M.get(signals.object_name, 0.05) * scale[0]), 2)
    cv2.ellipse(frame, tuple(pb + [0, 3]), (obj_half_width + 4, obj_half_width // 2 + 2), 0, 0, 360, (90, 70, 50), -1)
    cv2.rectangle(frame, tuple(pt - [obj_half_width, 0]), tuple(pb + [obj_half_width, 0]),
                  _object_colour(signals.object_name), -1)

    wrist = signals.hand_position_m[i].astype(float)
    w, x, y, z = signals.orientation_wxyz[i].astype(float)
    yaw = np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    roll = np.arctan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    along = np.array([np.cos(yaw), np.sin(yaw), 0.0])
    side = np.array([-np.sin(yaw), np.cos(yaw), 0.0])
    tip = wrist + 0.055 * along  # end of the palm
    grasp = wrist + HAND_LENGTH_M * along
    palm_half = 0.04 * max(abs(np.cos(roll)), 0.35)
    (pw, ptip), hand_scale = project(np.stack([wrist, tip]))
    palm_corners, _ = project(np.stack([wrist + palm_half * side, wrist - palm_half * side,
                                        tip - palm_half * side, tip + palm_half * side]))
    cv2.fillPoly(frame, [palm_corners], SKIN_RGB)
    cv2.line(frame, tuple(pw), tuple(project(wrist - 0.15 * along)[0][0]), SKIN_RGB, max(int(0.05 * hand_scale[0]), 3))

    aperture = float(signals.grip_aperture_m[i])
    force = signals.force_n[i]
    # Top view of a grasp: the thumb on one side of the grasp point, the fingers stacked on the other.
    bases = [tip + palm_half * side]
    finger_tips = [grasp + (0.5 * aperture + 0.008) * side]
    for j in range(1, len(FINGERS)):
        offset = (0.012 - 0.011 * (j - 1)) * along
        bases.append(tip - 0.6 * palm_half * side + offset)
        finger_tips.append(grasp - (0.5 * aperture + 0.008) * side + offset)
    thickness = max(int(0.014 * hand_scale[1]), 2)
    for j, (b, t) in enumerate(zip(bases, finger_tips)):
        (pb2, pt2), _ = project(np.stack([b, t]))
        colour = CONTACT_RGB if force[j] > CONTACT_THRESHOLD_N else SKIN_RGB
        cv2.line(frame, tuple(pb2), tuple(pt2), SKIN_RGB, thickness)
        cv2.circle(frame, tuple(pt2), thickness, colour, -1)

    bar_width = max(width // 40, 4)
    for j, name in enumerate(FINGERS):
        left = 10 + j * (bar_width + 6)
        full = int(0.25 * height)
        level = int(full * min(float(force[j]) / FORCE_BAR_FULL_SCALE_N, 1.0))
        cv2.rectangle(frame, (left, height - 10 - full), (left + bar_width, height - 10), (40, 40, 40), -1)
        cv2.rectangle(frame, (left, height - 10 - level), (left + bar_width, height - 10), CONTACT_RGB, -1)
        cv2.putText(frame, name[0].upper(), (left, height - 14 - full), cv2.FONT_HERSHEY_SIMPLEX, 0.4,
                    (240, 240, 240), 1, cv2.LINE_AA)
    cv2.putText(frame, f"{signals.action} / {signals.gesture} / {signals.object_name}", (10, 20),
                cv2.FONT_HERSHEY_SIMPLEX, 0.5, (240, 240, 240), 1, cv2.LINE_AA)
    return frame
