"""Both nodes' ``main()``: one spine, the Jazzy demo nodes' ``main`` (try/except/finally and
``try_shutdown``), with what each node does in its own three steps: build, spin, close.

Exit codes: what ``spin`` returns (0 when it returns nothing), 0 for a Ctrl-C or an external
shutdown, 2 for a bad parameter while the node is built (said on stderr, prefixed
``ctrlz <name>:``). Anything else raises, except where rclpy's context is already shut down.
"""

import sys
from typing import Callable, Optional, Sequence

import rclpy
from rclpy.exceptions import InvalidParameterTypeException, InvalidParameterValueException
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.signals import SignalHandlerOptions

from .entry import phase

#: What a bad parameter raises while a node declares and checks its parameters.
BAD_PARAMETER = (ValueError, InvalidParameterTypeException, InvalidParameterValueException)


def run_node(name: str, build: Callable[[], Node], spin: Callable[[Node], Optional[int]],
             close: Optional[Callable[[Node], None]] = None, *,
             args: Optional[Sequence[str]] = None,
             signals: SignalHandlerOptions = SignalHandlerOptions.ALL) -> int:
    """
    Initialize rclpy, ``build`` the node, ``spin`` it until it is done, and always ``close`` it
    (before the node is destroyed), destroy it and shut rclpy down.

    :param name: The node's name in its error lines (``ctrlz trainer: ...``).
    :param signals: rclpy's signal handlers (the supervisor keeps SIGINT to Python: SIGTERM).
    :return: The exit code.
    """
    rclpy.init(args=args, signal_handler_options=signals)
    node = None
    code = 0
    try:
        phase('init')
        node = build()
        phase('node')
        code = spin(node) or 0
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except BAD_PARAMETER as exc:
        if node is not None:
            raise
        if rclpy.ok():
            print(f'ctrlz {name}: {exc}', file=sys.stderr)  # a bad parameter: say which, why
            code = 2
    except Exception:
        # rclpy's SIGINT handler shuts the context down at once, and Python raises
        # KeyboardInterrupt only at the next bytecode: a start-up step that touches the dead
        # context in between (a publisher, a timer, a guard condition) fails with RCLError.
        if rclpy.ok():
            raise
    finally:
        try:
            if node is not None:
                if close is not None:
                    close(node)
                node.destroy_node()
            rclpy.try_shutdown()
        except KeyboardInterrupt:  # a second Ctrl-C while cleaning up: leave quietly
            pass
    return code
