"""The facts every ForceBand package shares. Nothing else in the tree restates these numbers or names."""
import numpy as np

SAMPLE_RATE_HZ = 250.0
"""Cyton, IMU and fingertip sensors all sample at 250 Hz (paper section 3)."""

ANATOMICAL_CHANNELS = ("EPB", "ED", "EPL", "EI", "FDP", "FDS", "FCR", "FPL")
"""The muscle-aware 8-channel layout of paper appendix A, in Cyton channel order 1..8."""

FINGERS = ("thumb", "index", "middle", "ring", "pinky")
"""Column order of every per-finger force array and of FingerForces.force rows."""
GRIP_FINGERS = ("thumb", "index")
"""The pinch's fingers: the gripper's one force f is their mean (grip_force)."""


def grip_force(finger_forces):
    """(..., 5) per-finger forces in FINGERS order -> (...) f = mean(thumb, index), the grip force channel of
    the tokens and actions (a two-jaw gripper has one force where the pinch has two fingertips)."""
    return np.asarray(finger_forces)[..., [FINGERS.index(finger) for finger in GRIP_FINGERS]].mean(axis=-1)

IMU_CHANNELS = (
    "accel_x", "accel_y", "accel_z",
    "gyro_x", "gyro_y", "gyro_z",
    "quat_w", "quat_x", "quat_y", "quat_z",
)
"""The paper's D = 10 IMU dimensions in its order: acceleration (m/s^2), angular rate (rad/s), orientation."""

WINDOW_SECONDS = 5.0
WINDOW_SAMPLES = int(WINDOW_SECONDS * SAMPLE_RATE_HZ)
"""EMG2Force sees 5-s windows: N = 1250 samples at 250 Hz."""

CONTACT_THRESHOLD_N = 0.8
"""A finger is in contact when its force exceeds 0.8 N (paper section 5.2, binary contact detection)."""

TOPIC_EMG = "/forceband/emg"
TOPIC_IMU = "/forceband/imu"
TOPIC_FINGERTIP_FORCE = "/forceband/fingertip_force"
TOPIC_FINGER_FORCES_ESTIMATED = "/forceband/finger_forces"
TOPIC_FINGER_FORCES_LIVE = "/forceband/finger_forces_live"
"""Where `forceband collect` records emg2force_node's live estimate (remapped), so offline labelling can still
add TOPIC_FINGER_FORCES_ESTIMATED to the same bag."""
TOPIC_CAMERA = "/camera/image/compressed"
TOPIC_DIAGNOSTICS = "/diagnostics"

EVEN_CHANNELS = tuple(f"EVEN{i}" for i in range(1, 9))
"""The baseline layout of paper section 5.1: eight electrodes evenly spaced around the wrist, Cyton order 1..8."""

TOPIC_EE_ACTION = "/forceband/ee_action"
"""forceband_msgs/EndEffectorAction: the policy's a_t = [p; r6D; g; f] for the arm and the force controller."""
TOPIC_FORCE_CONTROLLER_STATE = "/forceband/force_controller/state"
"""forceband_msgs/ForceControllerState: its policy_paused field is the policy-pause handshake."""
TOPIC_TCP_POSE = "/forceband/arm/tcp_pose"
"""geometry_msgs/PoseStamped: the arm's TCP pose in the base frame (arm_node); the policy's hand token."""
TOPIC_GRIPPER_STATE = "/forceband/gripper/state"
"""forceband_msgs/GripperState: the measured jaw aperture (gripper_node); the policy's g."""
TOPIC_GRIP_FORCE = "/forceband/grip_force"
"""forceband_msgs/GripForce: the fingertip sensors' grip force (tip_force_node); the policy's f on the hand token."""

FRAME_EMG = "forceband_emg"
FRAME_IMU = "forceband_imu"
FRAME_FINGERTIPS = "forceband_fingertips"
FRAME_CAMERA = "forceband_camera"
"""header.frame_id of each stream as the driver and camera nodes stamp it (simulated bags use the same)."""
FRAME_SCENE = "scene"
"""header.frame_id of keypoints and object poses given in the table's scene frame (scene.yaml's T_scene_camera)."""
TARGET_NAME = "target"
"""ObjectPoses entry of the place target, beside the object's own (Table-2 name)."""
TRACKER_SOURCE_SYNTHETIC = "synthetic"
"""`source` of the HandKeypoints and ObjectPoses the synthetic demonstrator's scene reports."""

HAND_LANDMARKS = (
    "wrist",
    "thumb_cmc", "thumb_mcp", "thumb_ip", "thumb_tip",
    "index_mcp", "index_pip", "index_dip", "index_tip",
    "middle_mcp", "middle_pip", "middle_dip", "middle_tip",
    "ring_mcp", "ring_pip", "ring_dip", "ring_tip",
    "pinky_mcp", "pinky_pip", "pinky_dip", "pinky_tip",
)
"""The project's 21-point hand landmark order (MediaPipe's: wrist first). HandKeypoints.points rows follow it;
every keypoint reader maps its source's order onto this one (forceband_retarget/landmarks.py)."""
HAND_PALM = ("wrist", "thumb_cmc", "index_mcp", "middle_mcp", "ring_mcp", "pinky_mcp")
"""The palm's outline, in order around it: what the scene renderer fills, the arm mask hulls, the live view draws."""
HAND_FINGER_CHAINS = tuple(tuple(i for i, name in enumerate(HAND_LANDMARKS) if name.startswith(f"{finger}_"))
                           for finger in FINGERS)
"""Each finger's landmark indices from its base (the thumb's CMC, the others' MCP) to its tip, FINGERS order."""

TOPIC_HAND_KEYPOINTS = "/forceband/hand_keypoints"
"""forceband_msgs/HandKeypoints: one message per hand per camera frame."""
TOPIC_OBJECT_POSES = "/forceband/object_poses"
"""forceband_msgs/ObjectPoses: every tracked object of one camera frame."""
TOPIC_CAMERA_DEPTH = "/camera/depth/image"
"""sensor_msgs/Image (32FC1, metres): the depth frame of an RGB-D camera, stamped like its colour frame."""

CAMERA_FPS = 30.0
"""Demonstration video rate: the camera node's default and the synthetic demonstrator's render rate."""

GRIPPER_STROKE_MM = 85.0
"""Jaw stroke of the Robotiq 2F-85 (0 = closed, 85 mm = open): the robot simulator's gripper and the retargeted
human aperture both map g in [0, 1] onto it."""
