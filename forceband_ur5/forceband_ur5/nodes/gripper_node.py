"""gripper_node: a Robotiq 2F over the URCap socket (or Modbus RTU). Subscribes GripperCommand, publishes
GripperState at poll_rate_hz; a lost or garbled link is reported in GripperState.fault and /diagnostics and
retried every reconnect_period_s."""
import threading

from rclpy.node import Node

from forceband_driver.clock import FixedRatePacer
from forceband_driver.ros_common import (LATEST_QOS, DiagnosticsPublisher, ParameterSpec, declare_parameters, non_empty,
                                         non_negative, positive, run_node)
from forceband_msgs.msg import GripperCommand as GripperCommandMsg
from forceband_msgs.msg import GripperState
from forceband_ur5.robotiq.gripper import RobotiqGripper
from forceband_ur5.robotiq.registers import REGISTER_MAX, PositionCalibration
from forceband_ur5.robotiq.urcap import GripperLinkError, UrcapClient
from forceband_ur5.topics import TOPIC_GRIPPER_COMMAND, TOPIC_GRIPPER_STATE
from forceband_ur5.world.gripper import GripperCommand

NODE_NAME = "gripper_node"


def _count(value) -> bool:
    return 0 <= value <= REGISTER_MAX


class GripperNode(Node):
    def __init__(self, **kwargs):
        super().__init__(NODE_NAME, **kwargs)
        p = declare_parameters(self, (
            ParameterSpec("transport", "urcap", "urcap (URCap socket on the UR controller) or modbus (RS-485 adapter)",
                          lambda v: v in ("urcap", "modbus"), "transport must be 'urcap' or 'modbus'"),
            ParameterSpec("host", "127.0.0.1", "urcap: the UR controller's address", non_empty,
                          "host must be the UR controller's address"),
            ParameterSpec("port", 63352, "urcap: the Robotiq URCap server port", lambda v: 0 < v < 65536,
                          "port must be 1..65535"),
            ParameterSpec("serial_port", "/dev/ttyUSB0", "modbus: the RS-485 adapter"),
            ParameterSpec("modbus_slave_id", 9, "modbus: the gripper's slave id", lambda v: 1 <= v <= 247,
                          "modbus_slave_id must be 1..247 (Robotiq default 9)"),
            ParameterSpec("poll_rate_hz", 50.0, "GripperState rate", positive, "poll_rate_hz must be positive"),
            ParameterSpec("timeout_s", 0.5, "reply timeout of the link", positive, "timeout_s must be positive"),
            ParameterSpec("reconnect_period_s", 1.0, "retry period of a lost link", positive,
                          "reconnect_period_s must be positive"),
            ParameterSpec("open_count", 0, "calibration: position count at the open end", _count,
                          f"open_count must be a position count 0..{REGISTER_MAX}"),
            ParameterSpec("open_mm", 85.0, "calibration: measured aperture at open_count", positive,
                          "open_mm must be positive"),
            ParameterSpec("closed_count", 255, "calibration: position count at the closed end", _count,
                          f"closed_count must be a position count 0..{REGISTER_MAX}"),
            ParameterSpec("closed_mm", 0.0, "calibration: measured aperture at closed_count", non_negative,
                          "closed_mm must be >= 0"),
        ))
        self._params = p
        self._calibration = PositionCalibration(p["open_count"], float(p["open_mm"]), p["closed_count"],
                                                float(p["closed_mm"]))
        self._publisher = self.create_publisher(GripperState, TOPIC_GRIPPER_STATE, 10)
        self.create_subscription(GripperCommandMsg, TOPIC_GRIPPER_COMMAND, self._on_command, LATEST_QOS)
        self._diagnostics = DiagnosticsPublisher(self, f"robotiq-{p['transport']}")
        self._pending = None
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._fault = ""
        self._thread = threading.Thread(target=self._device_loop, daemon=True)
        self._thread.start()

    def _make_transport(self):
        p = self._params
        if p["transport"] == "urcap":
            return UrcapClient(p["host"], p["port"], p["timeout_s"])
        from forceband_ur5.robotiq.modbus import ModbusRtuTransport
        return ModbusRtuTransport(p["serial_port"], p["modbus_slave_id"], p["timeout_s"])

    def _on_command(self, msg: GripperCommandMsg) -> None:
        command = GripperCommand(msg.aperture_mm, msg.speed_mm_s, msg.force_limit_n)
        if not command.finite:
            self.get_logger().warning(f"ignoring a non-finite gripper command {command}", throttle_duration_sec=5.0)
            return
        with self._lock:
            self._pending = command

    def _publish(self, reading=None) -> None:
        msg = GripperState()
        msg.header.stamp = self.get_clock().now().to_msg()
        msg.fault = self._fault
        if reading is not None:
            msg.activated = reading.activated
            msg.position = reading.position
            msg.requested_position = reading.requested_position
            msg.aperture_mm = float(reading.aperture_mm)
            msg.object_status = reading.object_status
            msg.object_detected = reading.object_detected
        self._publisher.publish(msg)

    def _report(self, level: str, message: str) -> None:
        self._diagnostics.publish([("link", level, message, {"transport": self._params["transport"]})])

    def _device_loop(self) -> None:
        period = 1.0 / self._params["poll_rate_hz"]
        transport = self._make_transport()
        gripper = RobotiqGripper(transport, self._calibration)
        while not self._stop.is_set():
            try:
                transport.connect()
                gripper.activate()
                self._fault = ""
                self._report("ok", "connected and activated")
                self.get_logger().info("gripper connected and activated")
                pacer = FixedRatePacer(period)
                while not self._stop.is_set():
                    with self._lock:
                        command, self._pending = self._pending, None
                    if command is not None:
                        gripper.command(command)
                    self._publish(gripper.read())
                    pacer.wait()
            except GripperLinkError as error:
                transport.close()
                self._fault = f"{error}; retrying every {self._params['reconnect_period_s']} s"
                self.get_logger().error(self._fault, throttle_duration_sec=5.0)
                self._report("error", self._fault)
                self._publish()
                self._stop.wait(self._params["reconnect_period_s"])
        transport.close()

    def destroy_node(self):
        self._stop.set()
        self._thread.join(timeout=3.0)
        return super().destroy_node()


def main(args=None) -> int:
    return run_node(GripperNode, "forceband_ur5", NODE_NAME, args)
