"""The arm behind one interface: RtdeArm (a real UR5 through ur_rtde) and SimArm (the kinematic world TCP),
both wrapped by SafeArm (workspace box, speed/acceleration limits, command watchdog)."""
