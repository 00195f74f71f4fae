"""The supervisor's entry point, light enough to catch a Ctrl-C during the imports.

``ctrlz_ros.supervisor_node`` imports rclpy and numpy, which takes a second or more under load;
a Ctrl-C then raises KeyboardInterrupt from inside an import, before rclpy's own handler is
installed. Importing it here, inside a ``try``, makes that an ordinary exit 0 like any other
Ctrl-C (agent_node.trainer_main does the same for the trainer).
"""

import sys


def main(args=None) -> int:
    """Run :func:`ctrlz_ros.supervisor_node.main`; Ctrl-C while importing it exits 0."""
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
