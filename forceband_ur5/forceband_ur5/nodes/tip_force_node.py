"""tip_force_node: reads the fingertip force sensors in a thread at rate_hz (>= 200 Hz), stamps each reading at
read time and publishes GripForce (per-sensor forces + grip force). Backends: paxini (paxini-sdk), serial
(generic line protocol), sim (Table-2 object at the gripper's aperture)."""
import threading
import time

from rclpy.node import Node

from forceband_driver.ros_common import DiagnosticsPublisher
from forceband_msgs.msg import GripForce, GripperState
from forceband_ur5.nodes.params import ParameterError, declare_checked, positive, run_node
from forceband_ur5.tipforce.sources import (PaxiniSource, SensorError, SerialLineSource, SimSource,
                                            grip_force)
from forceband_ur5.topics import TOPIC_GRIP_FORCE, TOPIC_GRIPPER_STATE
from forceband_ur5.world.objects import OBJECTS

NODE_NAME = "tip_force_node"
MIN_RATE_HZ = 200.0


class TipForceNode(Node):
    def __init__(self, source=None, **kwargs):
        """source: a force source to read instead of the one the backend parameter builds (robot-sim)."""
        super().__init__(NODE_NAME, **kwargs)
        p = declare_checked(self, {
            "backend": ("sim", lambda v: v in ("paxini", "serial", "sim"), "backend must be paxini, serial or sim"),
            "ports": (["/dev/ttyUSB1", "/dev/ttyUSB2", "/dev/ttyUSB3", "/dev/ttyUSB4"],
                      lambda v: len(v) > 0 and all(isinstance(x, str) for x in v), "ports: one serial port per "
                      "Paxini board (paxini) or one port (serial)"),
            "sensor_jaws": ([0, 0, 1, 1], lambda v: len(v) > 0 and set(v) <= {0, 1},
                            "sensor_jaws: 0 or 1 per sensor, the jaw it sits on"),
            "counts_per_newton": (10.0, positive, "counts_per_newton (Paxini Fz counts per N) must be positive"),
            "baudrate": (921600, lambda v: isinstance(v, int) and v > 0, "baudrate must be a positive integer"),
            "rate_hz": (250.0, lambda v: isinstance(v, (int, float)) and v >= MIN_RATE_HZ,
                        f"rate_hz must be at least {MIN_RATE_HZ} Hz (the force loop needs fresh data)"),
            "zero_on_start": (True, lambda v: isinstance(v, bool), "zero_on_start must be true or false"),
            "sim_object": ("mustard", lambda v: v in OBJECTS, f"sim_object must be one of {list(OBJECTS)}"),
            "reconnect_period_s": (1.0, positive, "reconnect_period_s must be positive"),
        })
        self._params = p
        if p["backend"] == "paxini" and len(p["ports"]) != len(p["sensor_jaws"]):
            raise ParameterError(f"{len(p['ports'])} ports but {len(p['sensor_jaws'])} sensor_jaws entries: give "
                                 "one jaw per Paxini board")
        self._publisher = self.create_publisher(GripForce, TOPIC_GRIP_FORCE, 50)
        self._diagnostics = DiagnosticsPublisher(self, f"fingertip-{p['backend']}")
        self._sim = source
        if source is None and p["backend"] == "sim":
            self._sim = SimSource(p["sim_object"], p["sensor_jaws"])
            self.create_subscription(GripperState, TOPIC_GRIPPER_STATE, self._on_gripper, 10)
        self.published = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._loop, daemon=True)
        self._thread.start()

    def _on_gripper(self, msg: GripperState) -> None:
        if msg.fault == "":
            self._sim.aperture_mm = msg.aperture_mm

    def _open(self):
        p = self._params
        if p["backend"] == "paxini":
            return PaxiniSource(p["ports"], p["counts_per_newton"], p["baudrate"], p["zero_on_start"])
        if p["backend"] == "serial":
            return SerialLineSource(p["ports"][0], len(p["sensor_jaws"]), p["baudrate"])
        return self._sim

    def _loop(self) -> None:
        p = self._params
        period = 1.0 / p["rate_hz"]
        while not self._stop.is_set():
            source = None
            try:
                source = self._open()
                next_tick = time.monotonic()
                while not self._stop.is_set():
                    forces = source.read()
                    msg = GripForce(sensor_forces_n=[float(f) for f in forces],
                                    grip_force_n=grip_force(forces, p["sensor_jaws"]))
                    msg.header.stamp = self.get_clock().now().to_msg()
                    self._publisher.publish(msg)
                    self.published += 1
                    next_tick += period
                    delay = next_tick - time.monotonic()
                    if delay > 0:
                        time.sleep(delay)
                    else:
                        next_tick = time.monotonic()
            except SensorError as error:
                message = f"{error}; retrying every {p['reconnect_period_s']} s"
                self.get_logger().error(message, throttle_duration_sec=5.0)
                self._diagnostics.publish([("sensors", "error", message, {"backend": p["backend"]})])
                self._stop.wait(p["reconnect_period_s"])
            finally:
                if source is not None and source is not self._sim:
                    source.close()

    def destroy_node(self):
        self._stop.set()
        self._thread.join(timeout=3.0)
        return super().destroy_node()


def main(args=None) -> int:
    return run_node(TipForceNode, NODE_NAME, args)
