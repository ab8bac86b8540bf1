"""rclpy message classes from rosbag2 type names ("pkg/msg/Name"), for the recorder and replay shells."""
import importlib


def message_class(msgtype: str):
    """The generated Python class of a ROS message type; a clear error when its package is not installed."""
    package, kind, name = msgtype.split("/")
    try:
        return getattr(importlib.import_module(f"{package}.{kind}"), name)
    except (ImportError, AttributeError) as error:
        raise LookupError(f"message type {msgtype} is not installed in this environment ({error}); "
                          f"install its package or leave the topic out") from error
