"""Suite-wide isolation: each pytest process gets its own DDS domain on loopback, so concurrent
runs on one machine never see each other's topics."""
import os

os.environ["ROS_DOMAIN_ID"] = str(10 + os.getpid() % 90)
os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
os.environ.setdefault("OMP_NUM_THREADS", "1")

import pytest


class RosGraph:
    """Real rclpy nodes spinning in a background executor for the duration of one test (single-threaded,
    as the nodes run in production: see forceband_driver.ros_common.spin)."""

    def __init__(self):
        import rclpy
        from rclpy.executors import SingleThreadedExecutor

        from forceband_driver.ros_common import BackgroundSpinner

        self.context = rclpy.Context()
        rclpy.init(context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self._spinner = BackgroundSpinner(self.executor)
        self._nodes = []

    def add(self, node):
        self._nodes.append(node)
        self.executor.add_node(node)
        return node

    def node(self, name: str):
        import rclpy

        return self.add(rclpy.create_node(name, context=self.context))

    def wait_for(self, predicate, timeout_s: float = 10.0, poll_s: float = 0.02) -> bool:
        import time

        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if predicate():
                return True
            time.sleep(poll_s)
        return predicate()

    def close(self):
        self._spinner.stop()
        for node in self._nodes:
            self.executor.remove_node(node)
            node.destroy_node()
        self.executor.shutdown(timeout_sec=2.0)
        self.context.try_shutdown()


@pytest.fixture
def ros_graph():
    """Nodes added with ros_graph.add(node) / ros_graph.node(name) spin until the test ends.
    Create nodes with context=ros_graph.context."""
    graph = RosGraph()
    yield graph
    graph.close()
