"""``ctrlz``: the operator's command line. ``ctrlz --help`` lists the subcommands."""

import argparse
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
    args = parser().parse_args(argv)
    try:
        return args.run(args)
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
