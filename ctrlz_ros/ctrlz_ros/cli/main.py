"""``ctrlz``: the operator's command line. ``ctrlz --help`` lists the subcommands."""

import argparse
import os
import sys

from ctrlz_msgs_py.records import ContractError

from . import CliError, export, history, record, revert, status, USAGE, watch

SUBCOMMANDS = (status, watch, revert, history, export, record)


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog='ctrlz', description='Operate ctrlz supervisors and trainers. The ROS domain is '
        'ROS_DOMAIN_ID, as for any node (source setup.bash). Exit codes: 0 done, 1 refused or '
        'failed, 2 bad usage, 3 nothing answered in time.')
    sub = p.add_subparsers(dest='command', metavar='COMMAND', required=True)
    for module in SUBCOMMANDS:
        module.add_parser(sub)
    return p


def main(argv=None) -> int:
    try:
        return _run(argv)
    except BrokenPipeError:
        # `ctrlz history | head`: the reader left. Quiet, as cat is; stdout goes to /dev/null
        # so that the interpreter's own flush at exit does not raise it again.
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 0


def _run(argv) -> int:
    try:
        args = parser().parse_args(argv)
    except SystemExit:
        sys.stdout.flush()  # `ctrlz --help | head -1`: the closed pipe fails here
        raise
    try:
        code = args.run(args)
        sys.stdout.flush()  # a closed pipe fails here, inside the handler, not at exit
        return code
    except CliError as exc:
        print(f'ctrlz {args.command}: {exc}', file=sys.stderr)
        return exc.code
    except ContractError as exc:
        print(f'ctrlz {args.command}: {exc}', file=sys.stderr)
        return USAGE
    except KeyboardInterrupt:
        return 0


if __name__ == '__main__':
    sys.exit(main())
