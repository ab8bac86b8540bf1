"""The arm: safety layer on the simulated UR5, arm_node on real topics (sim backend), and the rtde backend.

RtdeArm is tested against a recording stand-in of ur_rtde's RTDEControlInterface / RTDEReceiveInterface.
This is the one fake in the robot tests, and deliberately so: no UR controller (or URSim) is reachable from
this machine, so the adapter boundary - which ur_rtde calls our Arm interface makes, with which arguments, and
how their failures are reported - is what can be tested here."""
import numpy as np
import pytest
from rclpy.parameter import Parameter

from forceband_driver.schema import TOPIC_EE_ACTION
from forceband_msgs.msg import EndEffectorAction
from forceband_ur5.arm.interface import ArmError, pose_from_action
from forceband_ur5.arm.rtde_arm import RtdeArm
from forceband_ur5.arm.safety import SafeArm, SafetyLimits
from forceband_ur5.arm.sim_arm import HOME_Q, SimArm, forward_kinematics, inverse_kinematics_step, tool_pose
from forceband_ur5.nodes.arm_node import ArmNode
from forceband_ur5.plans import TOP_DOWN_6D
from forceband_ur5.topics import TOPIC_JOINT_STATES, TOPIC_TCP_POSE

PERIOD = 0.008


def test_pose_from_action_orthonormalises_the_6d_rotation():
    pose = pose_from_action([0.4, 0.0, 0.2], [2.0, 0.0, 0.0, 0.3, -1.0, 0.0])
    assert pose[:3].tolist() == [0.4, 0.0, 0.2]
    assert np.allclose(np.abs(pose[3:]), [np.pi, 0.0, 0.0], atol=0.31)
    with pytest.raises(ValueError, match="parallel"):
        pose_from_action([0, 0, 0], [1, 0, 0, 2, 0, 0])


def test_inverse_kinematics_follows_the_tcp():
    q = HOME_Q.copy()
    target = tool_pose(HOME_Q) + np.array([0.05, -0.03, -0.04, 0.0, 0.0, 0.0])
    for _ in range(5):
        q = inverse_kinematics_step(q, target)
    assert np.allclose(forward_kinematics(q)[:3, 3], target[:3], atol=1e-5)


def test_safe_arm_clips_to_the_workspace_and_limits_speed():
    arm = SimArm()
    limits = SafetyLimits(max_speed_m_s=0.25)
    safe = SafeArm(arm, limits)
    far = np.concatenate([[2.0, 0.0, -1.0], arm.tcp_pose()[3:]])
    now = 0.0
    safe.command(far, now)
    assert "outside the workspace box" in safe.last_message
    previous = arm.tcp_pose()[:3]
    speeds = []
    for _ in range(400):
        now += PERIOD
        safe.command(far, now)
        safe.tick(now, PERIOD)
        position = arm.tcp_pose()[:3]
        speeds.append(np.linalg.norm(position - previous) / PERIOD)
        previous = position
    assert np.allclose(arm.tcp_pose()[:3], [limits.workspace_max_m[0], 0.0, limits.workspace_min_m[2]], atol=1e-3)
    assert max(speeds) <= 0.25 + 1e-6


def test_watchdog_stops_a_stale_command_stream():
    arm = SimArm()
    safe = SafeArm(arm, SafetyLimits(watchdog_s=0.05))
    target = arm.tcp_pose() + np.array([0.0, 0.2, 0.0, 0, 0, 0])
    safe.command(target, 0.0)
    for i in range(1, 6):
        safe.tick(i * PERIOD, PERIOD)
    assert not safe.stopped
    calls = arm.servo_calls
    health = safe.tick(0.2, PERIOD)
    assert safe.stopped and "watchdog" in health.message
    safe.tick(0.21, PERIOD)
    assert arm.servo_calls == calls, "no servo targets once the stream is stale"


def test_rejects_non_finite_targets():
    safe = SafeArm(SimArm(), SafetyLimits())
    with pytest.raises(ValueError, match="6 finite numbers"):
        safe.command([0.4, 0.0, float("nan"), 0, 0, 0], 0.0)


def test_arm_node_sim_backend_follows_actions_on_topics(ros_graph):
    node = ros_graph.add(ArmNode(context=ros_graph.context, parameter_overrides=[
        Parameter("backend", value="sim"), Parameter("rate_hz", value=125.0), Parameter("watchdog_s", value=0.5)]))
    probe = ros_graph.node("arm_probe")
    poses, joints = [], []
    from geometry_msgs.msg import PoseStamped
    from sensor_msgs.msg import JointState
    probe.create_subscription(PoseStamped, TOPIC_TCP_POSE, poses.append, 50)
    probe.create_subscription(JointState, TOPIC_JOINT_STATES, joints.append, 50)
    actions = probe.create_publisher(EndEffectorAction, TOPIC_EE_ACTION, 10)
    target = [0.45, 0.05, 0.20]

    def reached():
        actions.publish(EndEffectorAction(position_m=target, rotation_6d=list(TOP_DOWN_6D), aperture=1.0, force_n=0.0))
        return poses and abs(poses[-1].pose.position.y - target[1]) < 1e-3 and \
            abs(poses[-1].pose.position.z - target[2]) < 1e-3

    assert ros_graph.wait_for(reached, 15.0)
    assert len(joints[-1].position) == 6
    assert np.allclose(forward_kinematics(joints[-1].position)[:3, 3], target, atol=2e-3)
    assert node.health.ok


class RecordingRtde:
    """Stand-in for one ur_rtde interface object: records calls, answers with configurable state."""

    def __init__(self, hostname, frequency):
        self.calls = [("__init__", hostname, frequency)]
        self.connected = True
        self.protective_stop = False
        self.emergency_stop = False
        self.safety_mode = 1
        self.program_running = True
        self.servo_result = True
        self.raise_on_servo = False

    def _record(self, name, *args):
        self.calls.append((name, *args))

    def servoL(self, pose, speed, acceleration, time, lookahead_time, gain):
        self._record("servoL", list(pose), speed, acceleration, time, lookahead_time, gain)
        if self.raise_on_servo:
            raise RuntimeError("RTDE control script is not running")
        return self.servo_result

    def servoStop(self, a=10.0):
        self._record("servoStop", a)
        return True

    def stopScript(self):
        self._record("stopScript")

    def disconnect(self):
        self._record("disconnect")

    def isConnected(self):
        return self.connected

    def reconnect(self):
        self._record("reconnect")
        return False

    def isProgramRunning(self):
        return self.program_running

    def getActualTCPPose(self):
        return [0.4, 0.0, 0.3, 3.14159, 0.0, 0.0]

    def getActualQ(self):
        return [0.0, -1.5, 1.5, -1.5, -1.5, 0.0]

    def getSafetyMode(self):
        return self.safety_mode

    def isProtectiveStopped(self):
        return self.protective_stop

    def isEmergencyStopped(self):
        return self.emergency_stop


@pytest.fixture
def rtde():
    made = {}

    def control(hostname, frequency):
        made["control"] = RecordingRtde(hostname, frequency)
        return made["control"]

    def receive(hostname, frequency):
        made["receive"] = RecordingRtde(hostname, frequency)
        return made["receive"]

    arm = RtdeArm("ur5-controller", 125.0, lookahead_time_s=0.1, gain=300.0, factories=(control, receive))
    return arm, made["control"], made["receive"]


def test_rtde_streams_servol_with_the_period_lookahead_and_gain(rtde):
    arm, control, receive = rtde
    assert control.calls[0] == ("__init__", "ur5-controller", 125.0)
    safe = SafeArm(arm, SafetyLimits())
    target = np.array([0.41, 0.0, 0.3, 3.14159, 0.0, 0.0])
    safe.command(target, 0.0)
    assert safe.tick(0.001, PERIOD).ok
    name, pose, speed, acceleration, period, lookahead, gain = control.calls[-1]
    assert name == "servoL" and (period, lookahead, gain) == (PERIOD, 0.1, 300.0)
    assert pose[0] > 0.4 and pose[0] - 0.4 <= SafetyLimits().max_accel_m_s2 * PERIOD ** 2 + 1e-9
    assert pose[3:] == pytest.approx(target[3:].tolist())
    assert arm.tcp_pose().tolist() == receive.getActualTCPPose()
    assert arm.joint_positions().tolist() == receive.getActualQ()


@pytest.mark.parametrize("fault, message", [
    ("protective_stop", "protective stop"), ("emergency_stop", "emergency stop"),
    ("safety_mode", "safety mode"), ("program_running", "control script is not running"),
    ("connected", "connection to ur5-controller lost")])
def test_rtde_faults_stop_the_arm_with_a_clear_message(rtde, fault, message):
    arm, control, receive = rtde
    safe = SafeArm(arm, SafetyLimits())
    safe.command(np.array([0.41, 0.0, 0.3, 3.14159, 0.0, 0.0]), 0.0)
    assert safe.tick(0.001, PERIOD).ok
    values = {"protective_stop": True, "emergency_stop": True, "safety_mode": 3, "program_running": False,
              "connected": False}
    holder = control if fault == "program_running" else receive
    setattr(holder, fault, values[fault])
    servo_count = sum(call[0] == "servoL" for call in control.calls)
    health = safe.tick(0.002, PERIOD)
    assert not health.ok and message in health.message
    assert control.calls[-1][0] == "servoStop" or ("reconnect",) in receive.calls
    assert sum(call[0] == "servoL" for call in control.calls) == servo_count


def test_rtde_refused_and_failing_servo_are_reported(rtde):
    arm, control, _ = rtde
    control.servo_result = False
    with pytest.raises(ArmError, match="refused"):
        arm.servo([0.4, 0, 0.3, 3.14, 0, 0], PERIOD)
    control.servo_result, control.raise_on_servo = True, True
    safe = SafeArm(arm, SafetyLimits())
    safe.command(np.array([0.41, 0.0, 0.3, 3.14159, 0.0, 0.0]), 0.0)
    health = safe.tick(0.001, PERIOD)
    assert not health.ok and "servoL failed" in health.message


def test_rtde_connect_failure_is_explained():
    def refuse(hostname, frequency):
        raise RuntimeError("One of the RTDE input registers are already in use!")

    with pytest.raises(ArmError, match="cannot connect to the UR controller at ur5-offline"):
        RtdeArm("ur5-offline", 125.0, factories=(refuse, refuse))


def test_rtde_rejects_out_of_range_servo_settings():
    with pytest.raises(ValueError, match="lookahead_time_s"):
        RtdeArm("ur5-controller", 125.0, lookahead_time_s=0.5, factories=(RecordingRtde, RecordingRtde))


def test_rtde_close_stops_servo_and_script(rtde):
    arm, control, receive = rtde
    arm.close()
    names = [call[0] for call in control.calls]
    assert names[-3:] == ["servoStop", "stopScript", "disconnect"]
    assert receive.calls[-1] == ("disconnect",)
