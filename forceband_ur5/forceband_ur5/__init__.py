"""UR5 arm, Robotiq gripper, fingertip force sensing and the pre-grasp + force-PD controller, with emulators and a simulator."""
