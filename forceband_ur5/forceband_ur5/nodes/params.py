"""Parameters declared once, each with a check and the reason shown when a value is rejected - at start-up
(a clear error, no traceback) and on `ros2 param set` (the set is refused with the reason)."""
from rcl_interfaces.msg import ParameterDescriptor, SetParametersResult

from forceband_driver.ros_common import run_node as run_ros_node


class ParameterError(ValueError):
    pass


def declare_checked(node, specs: dict) -> dict:
    """specs: name -> (default, check(value) -> bool, reason). Returns the validated values."""
    values = {}
    for name, (default, check, reason) in specs.items():
        value = node.declare_parameter(name, default, ParameterDescriptor(description=reason,
                                                                          dynamic_typing=True)).value
        if not check(value):
            raise ParameterError(f"parameter {name}={value!r} rejected: {reason}")
        values[name] = value

    def on_set(parameters):
        for parameter in parameters:
            if parameter.name in specs:
                _, check, reason = specs[parameter.name]
                if not check(parameter.value):
                    return SetParametersResult(successful=False,
                                               reason=f"{parameter.name}={parameter.value!r}: {reason}")
                return SetParametersResult(successful=False,
                                           reason=f"{parameter.name} is read at start-up; restart the node to change it")
        return SetParametersResult(successful=True)

    node.add_on_set_parameters_callback(on_set)
    return values


def positive(value) -> bool:
    return isinstance(value, (int, float)) and value > 0


def run_node(node_class, node_name: str, args=None) -> int:
    """`ros2 run` entry of a robot node: its YAML, then command-line overrides; a rejected parameter
    ends with its reason."""
    return run_ros_node(node_class, "forceband_ur5", node_name, args, user_errors=(ParameterError,))
