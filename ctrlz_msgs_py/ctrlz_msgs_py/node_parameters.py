"""A parameter helper both nodes use: doubles that accept integer literals (``-p lr:=1``, and
``ros2 param set /node threshold 0``)."""

from rclpy.parameter import Parameter


def doubles_accept_integers(node, doubles) -> None:
    """
    Turn integer overrides of double parameters (``-p threshold:=0``) into doubles before they
    are declared, and integer values set later (``ros2 param set``) too.

    rclpy types a parameter by its default and refuses an override of another type, and the
    command line parses ``0`` as an integer. rclpy has no public hook between parsing the
    overrides and declaring, hence the one private dict; tests/test_trainer_lifecycle.py and
    tests/test_supervisor_ros.py check the behaviour, so an rclpy change shows up there.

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
