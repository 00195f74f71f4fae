"""The ctrlz demo (``make demo``): one supervised training run, live, then a plot and a summary.

By default it runs the setting where the committed evidence says Ctrl-Z helps: study (a)
(REINFORCE at lr 0.002 on InvertedPendulum-v5, 1M steps, N = 30, M = 20, Mann-Whitney at
threshold 0.05, decisions awaited), on the study's median seed, and compares it with the
committed baseline run of that seed; beside the one seed it prints the study's paired result over
all its seeds (computed from the committed runs in ``docs/results/threshold_sync/runs``).

It starts the trainer and the supervisor as two ROS 2 processes, exactly as ``ros2 run`` would
(the experiment tooling's launcher, :mod:`experiments.launch`), in a ROS domain of its own with
localhost-only discovery, and shows one updating progress line (steps, steps/s, last return,
checkpoint, reverts) with the supervisor's decisions printed as they happen
(:mod:`experiments.live`). At the end it writes ``<out>/demo.png`` (training-episode returns
against total env steps, the mean of each evaluation at its step, a vertical line at each
revert) and prints a summary (reverts and their targets, best checkpoint, mean lifetime return
over every episode lived and over training episodes, wall time). The baseline: the committed run
of the same seed where the settings are the study's (``--baseline committed``, the default), or
the same seed run here unaugmented (``--baseline run``; the default elsewhere), or none.

    make demo
    make demo DEMO_ARGS='--env Reacher-v5 --steps 20000 --no-baseline'
    bash scripts/with_env.sh .venv/bin/python -m scripts.demo --help
"""

import argparse
from pathlib import Path
import shutil
import sys
from typing import Dict, List, Optional, Tuple

from experiments.episodes import read_episodes, summarize, Summary
from experiments.figures import demo_plot
from experiments.files import log_tail
from experiments.domains import DomainPool
from experiments.launch import check_nodes_installed, install_signal_handlers, stop_all
from experiments.live import Live
from experiments.pair import PairResult, run_pair, thread_env
from experiments.params import check_trainer_params
from agent_node.config import ALGORITHMS, TrainerConfig
from ctrlz_ros.core.config import problem, SupervisorConfig
from ctrlz_ros.core.statistics import TESTS

#: The supervisor's test is its config's default; the threshold is the study's (below).
SUPERVISOR = SupervisorConfig()
#: N and M are the trainer's defaults (stdlib config: no torch here).
TRAINER = TrainerConfig()
REPO = Path(__file__).resolve().parent.parent
#: Study (a) with decisions awaited: its committed runs (baselines included) and its setting.
STUDY_RUNS = REPO / 'docs' / 'results' / 'threshold_sync' / 'runs'
#: (N and M are the committed runs' own, not whatever the defaults may become.)
STUDY = {'env': 'InvertedPendulum-v5', 'algo': 'reinforce', 'lr': 0.002, 'steps': 1_000_000,
         'train_episodes': 30, 'eval_episodes': 20, 'test': 'mann_whitney'}
#: The study's threshold where Ctrl-Z is significantly better per episode (the demo's default).
STUDY_THRESHOLD = 0.05


def run_one(label: str, run_dir: Path, namespace: str, trainer: Dict,
            supervisor: Optional[Dict], domain: int, total: int) -> PairResult:
    """One run from scratch in ``run_dir``, shown live; its log tails if it fails."""
    if run_dir.exists():
        shutil.rmtree(run_dir)
    run_dir.mkdir(parents=True)
    live = Live(label, run_dir, total, supervisor is not None)
    result = run_pair(run_dir, namespace, {**trainer, 'output_dir': str(run_dir.resolve())},
                      supervisor, domain, on_tick=live.tick, tick_s=0.5, extra_env=thread_env())
    live.finish()
    if not result.ok:
        print(f'\n{label} failed: {result.error}\n--- trainer.log (tail) ---\n'
              + log_tail(run_dir / 'trainer.log', 30), file=sys.stderr)
        if supervisor is not None:
            print('--- supervisor.log (tail) ---\n' + log_tail(run_dir / 'supervisor.log', 15),
                  file=sys.stderr)
    return result


def _dur(seconds: float) -> str:
    seconds = int(round(seconds))
    return f'{seconds // 60}m{seconds % 60:02d}s' if seconds >= 60 else f'{seconds}s'


def summary_lines(title: str, c: Summary, wall_s: float) -> List[str]:
    """The Ctrl-Z run's part of the summary."""
    lines = ['', f'=== {title} ===',
             f'Ctrl-Z   : {c.env_steps} env steps ({c.eval_steps} in evaluation, '
             f'{100 * c.eval_steps / max(1, c.env_steps):.1f}%), {c.train_episodes} '
             f'training episodes, {c.evaluations} evaluations, wall {_dur(wall_s)}']
    if c.reverts:
        targets: Dict[int, int] = {}
        for _, cp in c.reverts:
            targets[cp] = targets.get(cp, 0) + 1
        lines.append(f'  reverts  : {len(c.reverts)}, to checkpoint(s) ' + ', '.join(
            f'{cp}' + (f' x{n}' if n > 1 else '') for cp, n in targets.items()))
        shown = 8
        for step, cp in c.reverts[:shown]:
            mean = c.eval_means.get(cp)
            lines.append(f'    at step {step:>7} -> checkpoint {cp}'
                         + (f' (evaluation mean {mean:.1f})' if mean is not None else ''))
        if len(c.reverts) > shown:
            lines.append(f'    ... and {len(c.reverts) - shown} more (see demo.png)')
    else:
        lines.append('  reverts  : none')
    if c.best is not None:
        cp, mean, step = c.best
        lines.append(f'  best checkpoint: {cp} (evaluation mean {mean:.1f}, at step {step})')
    lines.append(_returns_line(c))
    return lines


def _returns_line(s: Summary) -> str:
    return (f'  mean lifetime return (every episode, evaluation included): {s.lifetime:.2f}; '
            f'training episodes only: {s.train_lifetime:.2f}; step-weighted: '
            f'{s.step_weighted:.2f}')


def baseline_lines(c: Summary, b: Summary, origin: str) -> List[str]:
    """The baseline's part of the summary, and the difference."""
    return [f'baseline : {b.env_steps} env steps, {b.train_episodes} training episodes, '
            f'{origin}', _returns_line(b),
            f'Ctrl-Z - baseline: {c.lifetime - b.lifetime:+.2f} mean lifetime return, '
            f'{c.step_weighted - b.step_weighted:+.2f} step-weighted '
            '(one seed: an anecdote, not a result)']


def in_study(args) -> bool:
    """:return: Whether the demo's settings are study (a)'s, so that its committed runs apply."""
    return (all(getattr(args, k) == v for k, v in STUDY.items()) and args.hidden is None
            and args.start_steps is None)


def study_results() -> Optional[Dict]:
    """:return: The study's committed runs by (env, algo, variant), None when they are absent."""
    from experiments.report import load_runs
    if not STUDY_RUNS.is_dir():
        return None
    runs, _ = load_runs(STUDY_RUNS)
    by_key: Dict = {}
    for r in runs:
        by_key.setdefault(r.key, []).append(r)
    return by_key or None


def median_seed(res, threshold: float) -> Optional[int]:
    """:return: The seed whose committed paired difference (mean lifetime return, Ctrl-Z at
    ``threshold`` minus the baseline) is the median of the study's, the lower of the middle two
    for an even count: a typical seed, neither its best nor its worst."""
    diffs = _seed_differences(res, threshold)
    if not diffs:
        return None
    ranked = sorted(diffs, key=lambda kv: (kv[1], kv[0]))
    return ranked[(len(ranked) - 1) // 2][0]


def _seed_differences(res, threshold: float,
                      metric: str = 'lifetime') -> List[Tuple[int, float]]:
    key = (STUDY['env'], STUDY['algo'])
    base = {r.seed: getattr(r, metric) for r in res.get((*key, 'baseline'), [])}
    cell = res.get((*key, f'ctrlz-mann_whitney@{threshold:g}'), [])
    return [(r.seed, getattr(r, metric) - base[r.seed]) for r in cell if r.seed in base]


def study_lines(res, threshold: float, seed: int) -> List[str]:
    """The committed study's paired result over all its seeds, and where this seed stands."""
    from experiments.stats import paired_comparison, rng_for
    variant = f'ctrlz-mann_whitney@{threshold:g}'
    # seed order and the report's generator key: the same CI as the committed results.md
    by_seed = sorted(_seed_differences(res, threshold))
    if not by_seed:
        return [f'study (a): no committed runs at threshold {threshold:g}']
    cmp, per_step = (
        paired_comparison([d for _, d in sorted(_seed_differences(res, threshold, metric))],
                          10000, rng_for(0, 'paired', metric, STUDY['env'], STUDY['algo'],
                                         variant, 'baseline'))
        for metric in ('lifetime', 'step_weighted'))
    diffs = sorted(d for _, d in by_seed)
    mine = dict(_seed_differences(res, threshold)).get(seed)
    lines = [f'study (a), committed ({STUDY_RUNS.relative_to(REPO)}): Ctrl-Z at threshold '
             f'{threshold:g} minus the baseline, paired over {cmp.n} seeds: '
             f'{cmp.mean:+.1f} [{cmp.low:+.1f}, {cmp.high:+.1f}] mean lifetime return '
             f'(sign-flip p = {cmp.p_sign_flip:.3f}: {cmp.verdict}); per env step '
             f'{per_step.mean:+.1f} [{per_step.low:+.1f}, {per_step.high:+.1f}] '
             f'(p = {per_step.p_sign_flip:.3f}: {per_step.verdict}); '
             f'{sum(d > 0 for d in diffs)} of {len(diffs)} seeds ahead']
    if mine is not None:
        lines.append(f'  seed {seed} in the study: {mine:+.1f} (rank {diffs.index(mine) + 1} '
                     f'of {len(diffs)}, lowest first)')
    return lines


def parse_args(argv) -> argparse.Namespace:
    parser = argparse.ArgumentParser(prog='python -m scripts.demo',
                                     description=__doc__.split('\n\n')[0],
                                     formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    parser.add_argument('--env', default='InvertedPendulum-v5', help='Gymnasium MuJoCo task')
    parser.add_argument('--algo', default='reinforce', choices=ALGORITHMS,
                        help='learning algorithm')
    parser.add_argument('--lr', type=float, default=0.002,
                        help='learning rate (0.002: the paper\'s high-learning-rate study)')
    parser.add_argument('--steps', type=int, default=STUDY['steps'],
                        help='budget of env steps, evaluation steps included')
    parser.add_argument('--seed', type=int, default=None,
                        help='seed of the run (and baseline); default: in study (a)\'s setting '
                             'its median seed, else 0')
    parser.add_argument('--out', default='runs/demo',
                        help='output directory (its ctrlz/ and baseline/ are replaced)')
    parser.add_argument('--test', default=SUPERVISOR.test, choices=TESTS,
                        help="the supervisor's continual-improvement test")
    parser.add_argument('--threshold', type=float, default=STUDY_THRESHOLD,
                        help='revert when min rho < threshold (0: never); the default is study '
                             f"(a)'s best, not the supervisor's {SUPERVISOR.threshold:g}")
    parser.add_argument('--train-episodes', type=int, default=TRAINER.train_episodes,
                        help='N (the paper: 30)')
    parser.add_argument('--eval-episodes', type=int, default=TRAINER.eval_episodes,
                        help='M (the paper: 20)')
    parser.add_argument('--hidden', type=int, nargs='+', default=None,
                        help="hidden layer widths; None: the trainer's (400 300 for td3/ddpg, "
                             '32 32 for reinforce)')
    parser.add_argument('--start-steps', type=int, default=None,
                        help="random-action warm-up steps; None: the trainer's (1000 here)")
    parser.add_argument('--baseline', choices=('committed', 'run', 'none'), default='committed',
                        help="the baseline of the same seed: study (a)'s committed run where "
                             'the settings are its own (else run here), run here, or none')
    parser.add_argument('--no-baseline', dest='baseline', action='store_const', const='none',
                        help='the same as --baseline none')
    parser.add_argument('--keep-checkpoints', action='store_true',
                        help="keep the supervisor store's checkpoint blobs (megabytes each)")
    parser.add_argument('--window', type=int, default=10,
                        help='running-mean window of the plot, in episodes')
    args = parser.parse_args(argv)
    args.study = in_study(args)
    args.study_runs = study_results() if args.study else None  # read once: seed and summary
    if args.seed is None:
        res = args.study_runs
        args.seed = (median_seed(res, args.threshold) if res is not None else None) or 0
    if args.baseline == 'committed' and not (args.study and _committed_baseline(args.seed)):
        args.baseline = 'run'  # the committed runs are another setting's: run it here
    args.trainer = {'env': args.env, 'algo': args.algo, 'seed': args.seed,
                    'total_steps': args.steps, 'lr': args.lr,
                    'train_episodes': args.train_episodes, 'eval_episodes': args.eval_episodes,
                    'ctrlz': True, 'rolling': False, 'perturb_seed': -1,
                    'progress_period_s': 1.0}
    if args.hidden:
        args.trainer['reinforce_hidden' if args.algo == 'reinforce' else 'hidden'] = args.hidden
    if args.start_steps is not None:
        args.trainer['start_steps'] = args.start_steps
    try:
        check_trainer_params(args.trainer)
        threshold_problem = problem('threshold', args.threshold)
        if threshold_problem:
            raise ValueError(f'--{threshold_problem}')
    except (ValueError, TypeError) as exc:
        parser.error(str(exc))
    return args


def _committed_baseline(seed: int) -> Optional[Path]:
    """:return: The committed baseline run of ``seed`` in study (a), None without one."""
    path = (STUDY_RUNS / STUDY['env'] / STUDY['algo'] / 'baseline' / f'seed{seed}'
            / 'episodes.csv')
    return path if path.is_file() else None


def run_both(args, out: Path, domain: int):
    """:return: The Ctrl-Z run's and the baseline's results (None without a baseline), or
    None if a run failed."""
    supervisor = {'test': args.test, 'threshold': args.threshold,
                  'store_dir': str((out / 'ctrlz' / 'supervisor').resolve())}
    ctrlz = run_one('Ctrl-Z', out / 'ctrlz', '/demo', args.trainer, supervisor, domain,
                    args.steps)
    if not ctrlz.ok:
        return None
    if args.baseline != 'run':
        if (out / 'baseline').exists():
            shutil.rmtree(out / 'baseline')  # not this demo's: do not leave it next to it
        return ctrlz, None
    baseline = run_one('baseline', out / 'baseline', '/demo_baseline',
                       {**args.trainer, 'ctrlz': False}, None, domain, args.steps)
    return (ctrlz, baseline) if baseline.ok else None


def main(argv=None) -> int:
    args = parse_args(argv)
    try:  # the nodes must be installed before anything starts
        check_nodes_installed()
    except (LookupError, OSError) as exc:
        print(f'demo: {exc}', file=sys.stderr)
        return 2
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    domain = DomainPool().acquire()  # held for the process's life: no grid takes this id
    install_signal_handlers()
    print(f'ctrlz demo: {args.algo} on {args.env}, lr {args.lr:g}, seed {args.seed}, '
          f'{args.steps} steps, N={args.train_episodes} train / M={args.eval_episodes} eval '
          f'episodes, {args.test} test at threshold {args.threshold:g} (ROS domain {domain}, '
          f'localhost only) -> {out}/', flush=True)
    if args.study:
        print("  study (a)'s setting, where the committed evidence says Ctrl-Z helps per episode;"
              f' seed {args.seed}: the study\'s median seed unless --seed was given; baseline: '
              + ('the committed run of that seed' if args.baseline == 'committed'
                 else args.baseline), flush=True)
    try:
        results = run_both(args, out, domain)
    except KeyboardInterrupt:
        print('\ninterrupted', file=sys.stderr)
        return 130
    finally:
        stop_all()
    if results is None:
        return 1
    ctrlz, baseline = results
    if not args.keep_checkpoints:  # the evaluations stay in the store; the blobs are big
        for blobs in (out / 'ctrlz' / 'supervisor').glob('*/checkpoints'):
            shutil.rmtree(blobs, ignore_errors=True)
    c_ep = read_episodes(out / 'ctrlz' / 'episodes.csv')
    b_ep, origin, b_dir = None, '', None
    if baseline is not None:
        b_dir = out / 'baseline'
        b_ep = read_episodes(b_dir / 'episodes.csv')
        origin = f'run here, wall {_dur(baseline.wall_s)}'
    elif args.baseline == 'committed':
        b_dir = _committed_baseline(args.seed).parent
        b_ep, origin = read_episodes(b_dir / 'episodes.csv'), \
            f"study (a)'s committed run ({b_dir.relative_to(REPO)})"
    png = out / 'demo.png'
    title = (f'{args.algo.upper()} on {args.env}, lr {args.lr:g}, seed {args.seed}: Ctrl-Z '
             f'({args.test}, threshold {args.threshold:g})'
             + (' vs baseline' if b_ep is not None else ''))
    demo_plot(png, title, c_ep, b_ep, args.window,
              'baseline (committed run)' if args.baseline == 'committed' else 'baseline')
    c = summarize(c_ep)
    lines = summary_lines(title, c, ctrlz.wall_s)
    if b_ep is not None:
        lines += baseline_lines(c, summarize(b_ep), origin)
    if args.study_runs is not None:
        lines += study_lines(args.study_runs, args.threshold, args.seed)
    lines += [f'plot     : {png}', f'runs     : {out / "ctrlz"}'
              + (f', {b_dir}' if b_dir is not None else '')]
    text = '\n'.join(lines)
    print(text)
    (out / 'summary.txt').write_text(text.lstrip('\n') + '\n')
    return 0


if __name__ == '__main__':
    sys.exit(main())
