"""The pick-squeeze-place simulator: Table-2 objects, Robotiq 2F-85 dynamics, a kinematic UR5 TCP and the
contact/friction world that joins them (constants documented in each module)."""
