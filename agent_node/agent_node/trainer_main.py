"""The trainer's entry point, light enough to catch a Ctrl-C during the heavy imports.

``agent_node.trainer_node`` imports torch, Gymnasium and MuJoCo, which takes seconds; a Ctrl-C
then raises KeyboardInterrupt from inside an import. Importing it here, inside a ``try``,
makes that an ordinary exit 0 like any other Ctrl-C.
"""

import sys


def main(args=None) -> int:
    """Run :func:`agent_node.trainer_node.main`; Ctrl-C while importing it exits 0."""
    try:
        from agent_node.trainer_node import main as trainer_main
    except KeyboardInterrupt:
        return 0
    return trainer_main(args)


if __name__ == '__main__':
    sys.exit(main())
