"""Parameter helpers both nodes use: doubles that accept integer literals (``-p lr:=1``, and
``ros2 param set /node threshold 0``), and a descriptor made from a config field's facts."""

from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor
from rclpy.parameter import Parameter


def doubles_accept_integers(node, doubles) -> None:
    """
    Turn integer overrides of double parameters (``-p threshold:=0``) into doubles before they
    are declared, and integer values set later (``ros2 param set``) too.

    rclpy types a parameter by its default and refuses an override of another type, and the
    command line parses ``0`` as an integer. rclpy has no public hook between parsing the
    overrides and declaring, hence the one private dict; tests/ros/test_trainer_lifecycle.py and
    tests/ros/test_supervisor_ros.py check the behaviour, so an rclpy change shows up there.

    :param node: The node, before it declares ``doubles``.
    :param doubles: Names of its double parameters.
    """
    overrides = getattr(node, '_parameter_overrides', {})
    for name in doubles:
        param = overrides.get(name)
        if param is not None and param.type_ == Parameter.Type.INTEGER:
            overrides[name] = Parameter(name, Parameter.Type.DOUBLE, float(param.value))
    # And at run time: `ros2 param set /node threshold 0` sends an INTEGER, which rclpy refuses
    # for a DOUBLE before any on-set callback sees it; a pre-set callback runs before that.
    doubles = frozenset(doubles)

    def coerce(params):
        return [Parameter(p.name, Parameter.Type.DOUBLE, float(p.value))
                if p.name in doubles and p.type_ == Parameter.Type.INTEGER else p
                for p in params]

    node.add_pre_set_parameters_callback(coerce)


def describe(default, help_text: str, facts: dict) -> ParameterDescriptor:
    """:return: The descriptor of a parameter from its config field's facts
    (:func:`ctrlz_msgs_py.options.iter_options`): its help, range, choices and read-only flag."""
    descriptor = ParameterDescriptor(description=help_text, read_only=facts['read_only'])
    low, high = facts['low'], facts['high']
    if isinstance(default, float) and low is not None:
        descriptor.floating_point_range = [FloatingPointRange(from_value=float(low),
                                                              to_value=float(high))]
    elif isinstance(default, int) and not isinstance(default, bool) and low is not None:
        descriptor.integer_range = [IntegerRange(from_value=low, to_value=high, step=1)]
    if facts['choices']:
        descriptor.additional_constraints = 'one of ' + ', '.join(facts['choices'])
    return descriptor
