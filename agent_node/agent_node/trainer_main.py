"""The trainer's entry point, light enough to catch a Ctrl-C during the heavy imports.

``agent_node.trainer_node`` imports torch, Gymnasium, MuJoCo and rclpy, which takes seconds; a
Ctrl-C then raises KeyboardInterrupt from inside an import. Importing it here, inside a ``try``,
makes that an ordinary exit 0 like any other Ctrl-C.
"""

import sys


def main(args=None) -> int:
    """Run :func:`agent_node.trainer_node.main`; Ctrl-C while importing it exits 0."""
    try:
        from agent_node.trainer_node import main as trainer_main
    except (KeyboardInterrupt, ImportError) as exc:
        # A Ctrl-C inside a pybind11 extension's import (rclpy's, torch's) comes out as
        # ImportError('initialization failed') raised from the KeyboardInterrupt.
        if isinstance(exc, KeyboardInterrupt) or isinstance(exc.__cause__, KeyboardInterrupt):
            return 0
        raise
    return trainer_main(args)


if __name__ == '__main__':
    sys.exit(main())
