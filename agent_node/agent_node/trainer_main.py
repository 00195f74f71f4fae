"""The trainer's entry point: :func:`ctrlz_msgs_py.entry.run` of the node's ``main`` (a Ctrl-C
during the heavy imports exits 0; only the first SIGINT interrupts)."""

import sys

from ctrlz_msgs_py.entry import interrupt_once, run  # noqa: F401 (interrupt_once: the tests')


def _node_main():
    from agent_node.trainer_node import main as trainer_main
    return trainer_main


def main(args=None) -> int:
    """Run :func:`agent_node.trainer_node.main`; Ctrl-C while importing it exits 0."""
    return run(_node_main, args)


if __name__ == '__main__':
    sys.exit(main())
