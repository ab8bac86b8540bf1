"""ROS plumbing every node shell shares: stream QoS, /diagnostics, config lookup and the spin loop."""
import pathlib
import sys
from importlib import resources

import rclpy
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from forceband_driver.schema import TOPIC_DIAGNOSTICS

STREAM_QOS = QoSProfile(
    reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.VOLATILE,
    history=HistoryPolicy.KEEP_LAST,
    depth=2000,
)
"""Sensor streams: reliable so a recorder on the same machine never loses a block; 2000 messages
(8 s of per-sample IMU, far more of EMG blocks) absorb a subscriber that stalls for seconds."""

DIAGNOSTIC_LEVELS = {"ok": DiagnosticStatus.OK, "warn": DiagnosticStatus.WARN,
                     "error": DiagnosticStatus.ERROR, "stale": DiagnosticStatus.STALE}


class DiagnosticsPublisher:
    """Publishes diagnostic_msgs/DiagnosticArray the way diagnostic_updater would (one status per concern)."""

    def __init__(self, node, hardware_id: str):
        self._node = node
        self._hardware_id = hardware_id
        self._publisher = node.create_publisher(DiagnosticArray, TOPIC_DIAGNOSTICS, 10)

    def publish(self, statuses):
        """statuses: iterable of (name, level in DIAGNOSTIC_LEVELS, message, {key: value})."""
        array = DiagnosticArray()
        array.header.stamp = self._node.get_clock().now().to_msg()
        for name, level, message, values in statuses:
            array.status.append(DiagnosticStatus(
                level=DIAGNOSTIC_LEVELS[level],
                name=f"{self._node.get_name()}: {name}",
                message=message,
                hardware_id=self._hardware_id,
                values=[KeyValue(key=str(k), value=str(v)) for k, v in values.items()],
            ))
        self._publisher.publish(array)


def config_file(package: str, node_name: str) -> pathlib.Path:
    """The node's default parameter YAML: <share>/<package>/config/<node>.yaml once installed by
    colcon, the source tree's <package>/config/<node>.yaml in a development checkout."""
    try:
        from ament_index_python.packages import get_package_share_directory
        installed = pathlib.Path(get_package_share_directory(package)) / "config" / f"{node_name}.yaml"
        if installed.is_file():
            return installed
    except (LookupError, OSError, ValueError):
        pass
    source_tree = pathlib.Path(str(resources.files(package))).parent / "config" / f"{node_name}.yaml"
    if not source_tree.is_file():
        raise FileNotFoundError(f"no parameter file for {package}/{node_name}: looked for {source_tree}")
    return source_tree


def spin(node_factory, args=None) -> int:
    """Run one node until Ctrl-C or shutdown. Returns a process exit code.

    A SingleThreadedExecutor: every ForceBand node reads its device or runs its control loop in a
    thread of its own, so callbacks need no parallelism, and rclpy's MultiThreadedExecutor busy-spins
    on streams of hundreds of messages a second, holding the GIL and starving those threads (measured:
    a core saturated by 250 IMU callbacks/s, and a 125 Hz timer slowed to ~3 Hz)."""
    rclpy.init(args=args if args is not None else sys.argv)
    node = None
    try:
        node = node_factory()
        executor = SingleThreadedExecutor()
        executor.add_node(node)
        executor.spin()
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        if node is not None:
            node.destroy_node()
        if rclpy.ok():
            rclpy.shutdown()
    return 0


def run_node(node_factory, package: str, node_name: str, args=None, user_errors=()) -> int:
    """The console_scripts entry of every ForceBand node, i.e. what `ros2 run` starts.

    The node's YAML (config/<node>.yaml) is loaded first and the user's own --ros-args after it, so a
    `-p name:=value` or another --params-file overrides the file. A user error (a rejected parameter,
    or one of `user_errors`: a missing device, checkpoint or bag) ends with its reason and exit code 2,
    never a traceback."""
    from rclpy.exceptions import ParameterException

    defaults = config_file(package, node_name)
    argv = list(sys.argv if args is None else args)
    argv[1:1] = ["--ros-args", "--params-file", str(defaults), "--"]
    try:
        return spin(node_factory, argv)
    except ParameterException as error:
        print(f"{node_name}: bad parameter: {error}. See {defaults} for the expected types", file=sys.stderr)
    except tuple(user_errors) as error:
        print(f"{node_name}: {error}", file=sys.stderr)
    return 2
