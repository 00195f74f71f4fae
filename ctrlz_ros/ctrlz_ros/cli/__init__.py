"""``ctrlz``, the operator's command line: one module per subcommand, :mod:`.main` dispatches.

The pure parts (tables, the decision feed, actor selection, schema texts) need no ROS graph;
:mod:`.session` holds the one rclpy context a subcommand that talks to the graph uses. It
works on the pip route, where there is no ``ros2`` CLI.
"""

#: Exit codes: 0 done, 1 refused or failed, 2 bad usage (argparse), 3 nothing answered in time.
OK, FAILED, USAGE, NO_ANSWER = 0, 1, 2, 3


class CliError(Exception):
    """A failure to report in one line, with its exit code."""

    def __init__(self, message: str, code: int = FAILED):
        super().__init__(message)
        self.code = code


def help_text(doc: str) -> str:
    """:return: A module docstring's body (after its first paragraph) as ``--help`` text: the
    reST double backticks, which argparse prints as they are, taken out."""
    return doc.split('\n\n', 1)[1].replace('``', '')
