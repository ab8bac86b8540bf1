"""Retargeting of human hand keypoints and object poses to gripper pose, aperture and spatial-relation tokens."""
