"""The supervisor's entry point, light enough to catch a Ctrl-C during the imports.

``ctrlz_ros.supervisor_node`` imports rclpy and numpy, which takes a second or more under load;
a Ctrl-C then raises KeyboardInterrupt from inside an import, before rclpy's own handler is
installed. Importing it here, inside a ``try``, makes that an ordinary exit 0 like any other
Ctrl-C (agent_node.trainer_main does the same for the trainer).
"""

import signal
import sys


def interrupt_once() -> None:
    """
    Make the first SIGINT raise KeyboardInterrupt, as Python's own handler does, and ignore
    every later one (agent_node.trainer_main has the same).

    A terminal's Ctrl-C and ``ros2 launch``'s forwarded SIGINT reach a node milliseconds apart.
    A second KeyboardInterrupt raised while the first is handled lands in rclpy's C++ (a
    callback or a destructor during destroy_node: pybind11 aborts with ``terminate called``),
    cuts the cleanup short, or, once Python has reset SIGINT at exit, kills the process. A
    SIGINT ignored from the start (``cmd &`` in a script) stays ignored.
    """
    if signal.getsignal(signal.SIGINT) is not signal.default_int_handler:
        return
    interrupted = []

    def on_sigint(signum, frame):
        if interrupted:  # a second signal tripped before SIG_IGN took over
            return
        interrupted.append(signum)
        # SIG_IGN, not a Python function: Python keeps it through its own shutdown.
        signal.signal(signal.SIGINT, signal.SIG_IGN)
        raise KeyboardInterrupt

    signal.signal(signal.SIGINT, on_sigint)


def main(args=None) -> int:
    """Run :func:`ctrlz_ros.supervisor_node.main`; Ctrl-C while importing it exits 0."""
    interrupt_once()
    try:
        from ctrlz_ros.supervisor_node import main as supervisor_main
    except (KeyboardInterrupt, ImportError) as exc:
        # A Ctrl-C inside a pybind11 extension's import (rclpy's, torch's) comes out as
        # ImportError('initialization failed') raised from the KeyboardInterrupt.
        if isinstance(exc, KeyboardInterrupt) or isinstance(exc.__cause__, KeyboardInterrupt):
            return 0
        raise
    return supervisor_main(args)


if __name__ == '__main__':
    sys.exit(main())
