"""The supervisor's entry point, light enough to catch a Ctrl-C during the imports.

``ctrlz_ros.supervisor_node`` imports rclpy and numpy, which takes a second or more under load;
a Ctrl-C then raises KeyboardInterrupt from inside an import, before rclpy's own handler is
installed. Importing it here, inside a ``try``, makes that an ordinary exit 0 like any other
Ctrl-C (agent_node.trainer_main does the same for the trainer).
"""

import sys


def interrupted(exc: BaseException | None) -> bool:
    """Whether ``exc`` is a Ctrl-C or was raised because of one.

    rclpy loads its C extension through ``rpyutils.import_c_library``, which turns a
    KeyboardInterrupt inside that import into ``ImportError`` raised from it; that is still a
    Ctrl-C, not a broken install. (The same test as agent_node.trainer_main's: the two packages
    never import each other, and this module must not import anything heavy.)
    """
    for _ in range(32):  # a bound, in case a chain loops
        if exc is None:
            return False
        if isinstance(exc, KeyboardInterrupt):
            return True
        exc = exc.__cause__ or exc.__context__
    return False


def main(args=None) -> int:
    """Run :func:`ctrlz_ros.supervisor_node.main`; Ctrl-C while importing it exits 0."""
    try:
        from ctrlz_ros.supervisor_node import main as supervisor_main
    except (KeyboardInterrupt, ImportError) as exc:
        if interrupted(exc):
            return 0
        raise
    return supervisor_main(args)


if __name__ == '__main__':
    sys.exit(main())
