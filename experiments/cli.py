"""The command line: ``python -m experiments run GRID --out DIR`` and ``python -m experiments
report DIR``.

``run`` starts every run of the grid (envs x algos x seeds x variants) as two ROS 2 processes,
the trainer and, except for the baseline, a supervisor, in a ROS domain of the pair's own, up
to ``--jobs`` pairs at a time (see :mod:`experiments.runs`; the grid format is in
:mod:`experiments.grid`), or with ``--backend ray`` each run as one Ray task, on a local Ray
instance or the cluster at ``--address`` (see :mod:`experiments.ray_backend`). ``report``
reads the finished runs and writes plots, ``runs.csv``, ``episodes_tidy.csv`` and
``results.md`` (see :mod:`experiments.report`). Each node process gets ``OMP_NUM_THREADS=1``
unless the caller set it (:func:`experiments.pair.thread_env`).
"""

import argparse
import os
from pathlib import Path
import shutil
import sys
from typing import Tuple

from experiments import grid as grid_file
from experiments import ray_backend, runs, snapshot
from experiments.domains import DOMAIN_RANGE, DomainPool
from experiments.launch import check_nodes_installed, sigint_ignored
from experiments.params import trainer_command
from experiments.report import write_report


def cmd_run(args) -> int:
    """The ``run`` command. :return: 0, 1 if any run failed, 2 on a bad grid, 130 on Ctrl-C."""
    console = runs.Console()
    misplaced = [flag for flag, value in (('--address', args.address), ('--ray-cpus',
                 args.ray_cpus), ('--shared-out', args.shared_out)) if value is not None]
    if args.backend != 'ray' and misplaced:
        print(f'runner: {", ".join(misplaced)} only go with --backend ray', file=sys.stderr)
        return 2
    if args.ray_cpus is not None and args.ray_cpus < 1:
        print('runner: --ray-cpus must be >= 1', file=sys.stderr)
        return 2
    try:
        grid, specs = grid_file.load_grid(args.grid, steps=args.steps)
        check_nodes_installed()  # before anything starts
    except (grid_file.GridError, LookupError, OSError) as exc:
        print(f'runner: {exc}', file=sys.stderr)
        return 2
    out = Path(args.out)
    plan = runs.plan(specs, out)
    if plan.changed and not args.rerun_changed:
        print(f'runner: {len(plan.changed)} finished run(s) in {out} were made with other '
              f'settings than {args.grid} now asks for, e.g. {plan.changed[0].label}; use '
              'another --out, or --rerun-changed to redo them', file=sys.stderr)
        return 2
    todo = plan.todo + plan.changed
    if args.dry_run:
        for spec in todo:
            print(f'{spec.label}: ' + ' '.join(trainer_command(spec.namespace, spec.trainer)))
        print(f'{len(specs)} runs: {len(plan.skipped)} done, {len(todo)} to run')
        return 0
    if args.backend == 'ray' and todo:
        try:
            ray_backend.import_ray()
        except RuntimeError as exc:
            print(f'runner: {exc}', file=sys.stderr)
            return 2
    out.mkdir(parents=True, exist_ok=True)
    shutil.copyfile(args.grid, out / 'grid.json')  # the grid of the latest invocation
    name = grid.get('name', Path(args.grid).stem)
    header = f'{name}: {len(specs)} runs, {len(plan.skipped)} already done, {len(todo)} to run'
    if sigint_ignored():
        # The shell's choice for a background job, kept as Unix programs keep it.
        console.say(f'runner: SIGINT is ignored here (started with & by a script?): stop it '
                    f'with SIGTERM, kill {os.getpid()}')
    if args.backend == 'ray':
        console.say(f'{header}, on Ray -> {out}')
        return ray_backend.run_all(
            todo, len(specs), len(plan.skipped), out, console, args.timeout,
            args.keep_checkpoints, args.status_period, address=args.address,
            cpus=args.ray_cpus, shared_out=args.shared_out, domains=args.domains)
    pool = DomainPool(*args.domains)
    jobs = runs.default_jobs(args.jobs, pool, len(todo))
    console.say(f'{header}, {jobs} at a time -> {out}')
    return runs.run_all(todo, len(specs), len(plan.skipped), out, pool, jobs, console,
                        args.timeout, args.keep_checkpoints, args.status_period)


def _positive_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f'not an integer: {text!r}') from None
    if value <= 0:
        raise argparse.ArgumentTypeError(f'must be positive, got {value}')
    return value


def cmd_report(args) -> int:
    """The ``report`` command. :return: 0, or 1 if there is no finished run."""
    dst = Path(args.out) if args.out else Path(args.dir) / 'report'
    return write_report(Path(args.dir), dst, args.window, args.reps, args.bootstrap_seed,
                        args.until_step, args.holm_family)


def cmd_snapshot(args) -> int:
    """The ``snapshot`` command. :return: 0, or 1 if there was nothing to copy."""
    if args.restore:
        count = snapshot.restore(Path(args.src), Path(args.dst))
        print(f'snapshot: {count} finished run(s) restored into {args.dst}')
        return 0
    count = snapshot.snapshot(Path(args.src), Path(args.dst))
    print(f'snapshot: {count} finished run(s) of {args.src} copied to {args.dst}')
    return 0 if count else 1


def cmd_judge(args) -> int:
    """The ``judge`` command. :return: 0, or 1 when a study's runs are missing."""
    from experiments import judge
    return judge.main(Path(args.results), args.json)


def _parse_domains(text: str) -> Tuple[int, int]:
    try:
        low, high = (int(x) for x in text.split('-'))
    except ValueError:
        raise argparse.ArgumentTypeError(f'expected LOW-HIGH, got {text!r}') from None
    return low, high


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog='python -m experiments',
        description='Run a grid of ctrlz experiments, and report on them.',
        epilog=__doc__.split('\n\n', 1)[1] + '\n' + grid_file.__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = p.add_subparsers(dest='command', required=True)
    run = sub.add_parser('run', help='run (or resume) every run of a grid')
    run.add_argument('grid', help='grid file (JSON), e.g. experiments/grids/high_lr.json')
    run.add_argument('--out', required=True, help='directory of the runs')
    run.add_argument('--jobs', type=int, default=None,
                     help='runs at a time, local backend (default: os.cpu_count())')
    run.add_argument('--backend', choices=('local', 'ray'), default='local',
                     help='local: a process pool on this machine (default); ray: one Ray '
                          'task per run (the optional extra: make ray-deps)')
    run.add_argument('--address', default=None,
                     help='ray: join the Ray cluster at this address (auto or HOST:PORT); '
                          'default: start a local Ray instance')
    run.add_argument('--ray-cpus', type=int, default=None,
                     help='ray: CPUs of the local Ray instance (default: os.cpu_count())')
    run.add_argument('--shared-out', default=None, metavar='PATH',
                     help='ray: --out as every node sees it (a shared filesystem); tasks '
                          'write there. Default: each task returns its run directory to --out')
    run.add_argument('--steps', type=int, default=None,
                     help='override total_steps of every run')
    run.add_argument('--timeout', type=float, default=0.0,
                     help='wall-clock limit of one run in seconds (0: none)')
    run.add_argument('--domains', type=_parse_domains, default=DOMAIN_RANGE,
                     help='range LOW-HIGH of ROS domain ids for the pairs, one per running '
                          f'pair (default {DOMAIN_RANGE[0]}-{DOMAIN_RANGE[1]})')
    run.add_argument('--status-period', type=float, default=60.0,
                     help='seconds between overall progress lines (default 60)')
    run.add_argument('--keep-checkpoints', action='store_true',
                     help="keep the supervisor store's checkpoint blobs of finished runs")
    run.add_argument('--rerun-changed', action='store_true',
                     help='redo finished runs whose settings differ from the grid')
    run.add_argument('--dry-run', action='store_true', help='list the runs to do and stop')
    rep = sub.add_parser('report', help='plots and tables of the finished runs')
    rep.add_argument('dir', help='directory of the runs (the --out of run)')
    rep.add_argument('--out', default=None, help='report directory (default: DIR/report)')
    rep.add_argument('--window', type=int, default=10,
                     help='running-mean window of the learning curves, in episodes')
    rep.add_argument('--reps', type=int, default=10000, help='bootstrap resamples')
    rep.add_argument('--bootstrap-seed', type=int, default=0)
    rep.add_argument('--until-step', type=_positive_int, default=None, metavar='STEPS',
                     help='cut every run at this env step (the episodes that ended by then), '
                          'as a shorter budget would have run it')
    rep.add_argument('--holm-family', action='store_true',
                     help="add a table of every supervised cell against the baseline with Holm's"
                          ' correction over all of them, one family (as study (d) is judged)')
    snap = sub.add_parser('snapshot', help='copy finished runs (no supervisor store) to a '
                          'directory git keeps, or --restore them into a grid\'s --out')
    snap.add_argument('src', help='a grid\'s --out (with --restore: the snapshot)')
    snap.add_argument('dst', help='the snapshot (with --restore: the grid\'s --out)')
    snap.add_argument('--restore', action='store_true',
                      help='copy a snapshot back before resuming a grid')
    jud = sub.add_parser('judge', help='the pre-registered judgement of preset:=recommended '
                         'on the committed runs of studies (a), (c) and (d)')
    jud.add_argument('--results', default='docs/results',
                     help='the results directory (default docs/results)')
    jud.add_argument('--json', action='store_true', help='the judgement as JSON')
    return p


def main(argv=None) -> int:
    args = parser().parse_args(argv)
    commands = {'run': cmd_run, 'report': cmd_report, 'snapshot': cmd_snapshot,
                'judge': cmd_judge}
    return commands[args.command](args)
