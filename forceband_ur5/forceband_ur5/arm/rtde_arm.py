"""A real UR5 through ur_rtde: servoL streaming on RTDEControlInterface, state from RTDEReceiveInterface."""
import numpy as np

from forceband_ur5.arm.interface import Arm, ArmError, ArmHealth

SAFETY_MODE_NAMES = {1: "normal", 2: "reduced", 3: "protective stop", 4: "recovery", 5: "safeguard stop",
                     6: "system emergency stop", 7: "robot emergency stop", 8: "violation", 9: "fault",
                     10: "validate joint id", 11: "undefined", 12: "automatic mode safeguard stop",
                     13: "system three position enabling stop"}
"""UR RTDE safety_mode values (UR RTDE guide)."""


def _default_factories():
    import rtde_control
    import rtde_receive

    return rtde_control.RTDEControlInterface, rtde_receive.RTDEReceiveInterface


def _rtde_call(what: str, call, *args):
    """ur_rtde signals a dead link or a refused command with RuntimeError; say which call failed."""
    try:
        return call(*args)
    except RuntimeError as error:
        raise ArmError(f"ur_rtde {what} failed ({error}); check the connection to the UR controller") from error


class RtdeArm(Arm):
    """servoL(pose, speed, acceleration, time, lookahead_time, gain): ur_rtde ignores speed and acceleration
    in servo mode; time is the control period, lookahead (0.03..0.2 s) smooths, gain (100..2000) stiffens."""

    def __init__(self, hostname: str, frequency_hz: float, lookahead_time_s: float = 0.1, gain: float = 300.0,
                 stop_decel_m_s2: float = 2.5, factories=None):
        if not 0.03 <= lookahead_time_s <= 0.2:
            raise ValueError(f"lookahead_time_s must be within 0.03..0.2 s (ur_rtde), got {lookahead_time_s}")
        if not 100.0 <= gain <= 2000.0:
            raise ValueError(f"servo gain must be within 100..2000 (ur_rtde), got {gain}")
        control_factory, receive_factory = factories or _default_factories()
        self._hostname = hostname
        self._lookahead = lookahead_time_s
        self._gain = gain
        self._stop_decel = stop_decel_m_s2
        try:
            self._receive = receive_factory(hostname, frequency_hz)
            self._control = control_factory(hostname, frequency_hz)
        except RuntimeError as error:
            raise ArmError(f"cannot connect to the UR controller at {hostname} ({error}); check the address, that "
                           "the robot is powered on, in remote control mode, and that no other program holds "
                           "the RTDE interface") from error

    def health(self) -> ArmHealth:
        if not self._receive.isConnected() or not self._control.isConnected():
            for interface in (self._receive, self._control):
                if not interface.isConnected():
                    try:
                        interface.reconnect()
                    except RuntimeError:
                        pass
            if not self._receive.isConnected() or not self._control.isConnected():
                return ArmHealth(False, f"RTDE connection to {self._hostname} lost; reconnecting (check the "
                                        "network cable and the controller)")
        if self._receive.isEmergencyStopped():
            return ArmHealth(False, "emergency stop is pressed: release it and restart the arm on the teach pendant")
        if self._receive.isProtectiveStopped():
            return ArmHealth(False, "protective stop (collision or limit): clear the cause and unlock the "
                                    "protective stop on the teach pendant")
        mode = self._receive.getSafetyMode()
        if mode not in (1, 2):
            return ArmHealth(False, f"safety mode {SAFETY_MODE_NAMES.get(mode, mode)}: motion not allowed")
        if not self._control.isProgramRunning():
            return ArmHealth(False, "the RTDE control script is not running on the controller (stopped from the "
                                    "pendant?); restart the node or press play")
        return ArmHealth(True, "ok")

    def servo(self, pose, period_s: float) -> None:
        target = [float(v) for v in pose]
        if not _rtde_call("servoL", self._control.servoL, target, 0.0, 0.0, period_s, self._lookahead, self._gain):
            raise ArmError(f"servoL to {np.round(target, 4).tolist()} was refused by the controller")

    def stop(self) -> None:
        _rtde_call("servoStop", self._control.servoStop, self._stop_decel)

    def tcp_pose(self) -> np.ndarray:
        return np.asarray(_rtde_call("getActualTCPPose", self._receive.getActualTCPPose), dtype=float)

    def joint_positions(self) -> np.ndarray:
        return np.asarray(_rtde_call("getActualQ", self._receive.getActualQ), dtype=float)

    def close(self) -> None:
        try:
            _rtde_call("servoStop", self._control.servoStop, self._stop_decel)
            _rtde_call("stopScript", self._control.stopScript)
        finally:
            self._control.disconnect()
            self._receive.disconnect()
