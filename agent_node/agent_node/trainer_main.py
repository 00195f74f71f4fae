"""The trainer's entry point, light enough to catch a Ctrl-C during the heavy imports.

``agent_node.trainer_node`` imports torch, Gymnasium, MuJoCo and rclpy, which takes seconds; a
Ctrl-C then raises KeyboardInterrupt from inside an import. Importing it here, inside a ``try``,
makes that an ordinary exit 0 like any other Ctrl-C.
"""

import sys


def interrupted(exc: BaseException | None) -> bool:
    """Whether ``exc`` is a Ctrl-C or was raised because of one.

    rclpy loads its C extension through ``rpyutils.import_c_library``, which turns a
    KeyboardInterrupt inside that import into ``ImportError`` raised from it; that is still a
    Ctrl-C, not a broken install.
    """
    for _ in range(32):  # a bound, in case a chain loops
        if exc is None:
            return False
        if isinstance(exc, KeyboardInterrupt):
            return True
        exc = exc.__cause__ or exc.__context__
    return False


def main(args=None) -> int:
    """Run :func:`agent_node.trainer_node.main`; Ctrl-C while importing it exits 0."""
    try:
        from agent_node.trainer_node import main as trainer_main
    except (KeyboardInterrupt, ImportError) as exc:
        if interrupted(exc):
            return 0
        raise
    return trainer_main(args)


if __name__ == '__main__':
    sys.exit(main())
