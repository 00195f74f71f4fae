"""``ctrlz history NS --store DIR``: a trainer's checkpoints and their means, from a store."""

from pathlib import Path

from ctrlz_msgs_py import names

from . import CliError, FAILED


def open_store(directory: str):
    """:return: The HistoryStore at ``directory``; :class:`CliError` if there is none."""
    from ctrlz_ros.core.store import HistoryStore
    if not Path(directory).is_dir():
        raise CliError(f'no store at {directory}: give the supervisor\'s store_dir', FAILED)
    return HistoryStore(directory)


def scope(store, namespace: str, run_id=None):
    """
    :return: The store scoped to one trainer run of a namespace (``run_id``, else the run that
        changed last; the supervisor keeps one history per run); CliError if absent.
    """
    from ctrlz_ros.core.journal import latest_run
    ns = names.normalize_namespace(namespace)
    if ns not in store.namespaces():
        known = ', '.join(n or '/' for n in store.namespaces()) or 'none'
        raise CliError(f'{ns or "/"} is not in the store {store.directory} (it holds: {known})',
                       FAILED)
    if run_id is not None and run_id != '' and run_id not in store.runs(ns):
        raise CliError(f'run {run_id} of {ns or "/"} is not in the store (runs: '
                       f'{", ".join(store.runs(ns)) or "none"})', FAILED)
    return store.for_run(latest_run(store, ns) if run_id is None else run_id)


def load(store, namespace: str, run_id=None):
    """:return: ``(records, ids with weights, problems, state)`` of one namespace's run."""
    from ctrlz_ros.core.journal import load_scope
    return load_scope(scope(store, namespace, run_id), names.normalize_namespace(namespace))


def render(records, with_weights, state=None) -> str:
    """:return: The history as a table, best mean marked with ``*``."""
    best = max(records, key=lambda r: (r.mean, r.checkpoint_id), default=None)
    lines = [f'{"ID":>6}  {"MEAN":>12}  {"RETURNS":>7}  {"REEVALS":>7}  {"ENV STEP":>10}  WEIGHTS']
    for r in records:
        mark = ' *' if best is not None and r.checkpoint_id == best.checkpoint_id else ''
        step = '-' if r.env_step is None else str(r.env_step)
        lines.append(f'{r.checkpoint_id:>6}  {r.mean:>12.4f}  {len(r.returns):>7}  '
                     f'{r.reevaluations:>7}  {step:>10}  '
                     f'{"yes" if r.checkpoint_id in with_weights else "no"}{mark}')
    if best is not None:
        lines.append(f'{len(records)} checkpoints; * best mean: checkpoint {best.checkpoint_id}')
    if state:
        counters = ', '.join(f'{k} {v}' for k, v in sorted(state.items())
                             if isinstance(v, (int, float, str)))
        if counters:
            lines.append(f'state: {counters}')
    return '\n'.join(lines)


def run(args) -> int:
    store = open_store(args.store)
    records, with_weights, problems, state = load(store, args.namespace, args.run_id)
    print(render(records, with_weights, state))
    for problem in problems:
        print(f'warning: {problem}')
    return 0


def add_parser(sub):
    p = sub.add_parser('history', help="a trainer's checkpoints and means, from a store",
                       description='List the checkpoints a supervisor stored for NS (its '
                       'store_dir): id, mean return, number of returns, re-evaluations, env '
                       'step, whether the weights are stored. Needs no ROS graph.')
    p.add_argument('namespace', metavar='NS', help='trainer namespace, e.g. /robot1')
    p.add_argument('--store', required=True, metavar='DIR', help="the supervisor's store_dir")
    p.add_argument('--run', dest='run_id', default=None, metavar='RUN_ID',
                   help='the trainer run (default: the one that changed last)')
    p.set_defaults(run=run)
