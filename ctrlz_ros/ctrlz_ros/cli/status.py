"""``ctrlz status``: a table of the supervised trainers, from ``/diagnostics``."""

import time

from ctrlz_msgs_py.listening import DiagnosticsListener
from ctrlz_msgs_py.records import SupervisorStatus

LEVELS = {0: 'OK', 1: 'WARN', 2: 'ERROR', 3: 'STALE'}
COLUMNS = ('NAMESPACE', 'LEVEL', 'CHECKPOINTS', 'BEST', 'LAST', 'LAST RHO', 'REVERTS',
           'FAILED', 'MESSAGE')


def row(status: SupervisorStatus):
    """:return: The table cells of one trainer's status."""
    def opt(value):
        return '-' if value is None else str(value)

    rho = '-' if status.last_min_rho is None else f'{status.last_min_rho:.3g}'
    return (status.namespace or '/', LEVELS.get(status.level, str(status.level)),
            str(status.checkpoints), opt(status.best_checkpoint), opt(status.last_checkpoint),
            rho, str(status.reverts), str(status.failed_reverts), status.message)


def render(statuses) -> str:
    """:return: An aligned text table of the statuses, sorted by namespace."""
    rows = [COLUMNS] + [row(s) for s in sorted(statuses, key=lambda s: s.namespace)]
    widths = [max(len(r[i]) for r in rows) for i in range(len(COLUMNS) - 1)]
    lines = ['  '.join(c.ljust(w) for c, w in zip(r, widths)) + '  ' + r[-1] for r in rows]
    return '\n'.join(line.rstrip() for line in lines)


def run(args) -> int:
    from .session import Session, wait
    with Session('ctrlz_status') as session:
        listener = DiagnosticsListener(session.node)
        wait(lambda: listener.first_at, args.timeout,
             'no ctrlz supervisor published on /diagnostics')
        # One message per supervisor per period: give every supervisor time to speak.
        time.sleep(max(0.0, args.settle - (time.monotonic() - listener.first_at)))
        statuses = listener.snapshot()
    print(render(statuses.values()))
    return 0


def add_parser(sub):
    p = sub.add_parser('status', help='table of supervised trainers (from /diagnostics)',
                       description='Print one line per supervised trainer: level, '
                       'checkpoints, best and last checkpoint, last min rho, reverts.')
    p.add_argument('--timeout', type=float, default=5.0,
                   help='seconds to wait for a supervisor (default 5)')
    p.add_argument('--settle', type=float, default=1.5,
                   help='seconds to collect after the first message, so several supervisors '
                        'all show (default 1.5)')
    p.set_defaults(run=run)
