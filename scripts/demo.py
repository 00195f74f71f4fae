"""The ctrlz demo (``make demo``): one supervised training run, live, then a plot and a summary.

It starts the trainer and the supervisor as two ROS 2 processes, exactly as ``ros2 run`` would
(the experiment tooling's launcher, :mod:`experiments.launch`), in a ROS domain of its own with
localhost-only discovery, and shows one updating progress line (steps, steps/s, last return,
checkpoint, reverts) with the supervisor's decisions printed as they happen
(:mod:`experiments.live`). At the end it writes ``<out>/demo.png`` (training-episode returns
against total env steps, the mean of each evaluation at its step, a vertical line at each
revert) and prints a summary (reverts and their targets, best checkpoint, mean lifetime return
over training episodes, wall time). With ``--baseline`` (the default) it then runs the same seed
unaugmented and adds it to both.

    make demo
    make demo DEMO_ARGS='--env Reacher-v5 --steps 20000 --no-baseline'
    bash scripts/with_env.sh .venv/bin/python -m scripts.demo --help
"""

import argparse
from pathlib import Path
import shutil
import sys
from typing import Dict, List, Optional

from experiments.episodes import read_episodes, summarize, Summary
from experiments.figures import demo_plot
from experiments.files import log_tail
from experiments.launch import (
    check_nodes_installed, DomainPool, install_signal_handlers, stop_all,
)
from experiments.live import Live
from experiments.pair import PairResult, run_pair, thread_env
from experiments.params import check_trainer_params
from ctrlz_ros.config import problem, SupervisorConfig
from ctrlz_ros.statistics import TESTS

#: The supervisor's defaults (its test and threshold) are its config's.
SUPERVISOR = SupervisorConfig()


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
    lines.append(f'  mean lifetime return (training episodes): {c.lifetime:.2f}; '
                 f'step-weighted: {c.step_weighted:.2f}')
    return lines


def baseline_lines(c: Summary, b: Summary, wall_s: float) -> List[str]:
    """The baseline's part of the summary, and the difference."""
    return [f'baseline : {b.env_steps} env steps, {b.train_episodes} training episodes, '
            f'wall {_dur(wall_s)}',
            f'  mean lifetime return (training episodes): {b.lifetime:.2f}; '
            f'step-weighted: {b.step_weighted:.2f}',
            f'Ctrl-Z - baseline: {c.lifetime - b.lifetime:+.2f} mean lifetime return, '
            f'{c.step_weighted - b.step_weighted:+.2f} step-weighted '
            '(one seed: an anecdote, not a result; see `python -m experiments`)']


def parse_args(argv) -> argparse.Namespace:
    parser = argparse.ArgumentParser(prog='python -m scripts.demo',
                                     description=__doc__.split('\n\n')[0],
                                     formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    parser.add_argument('--env', default='InvertedPendulum-v5', help='Gymnasium MuJoCo task')
    parser.add_argument('--algo', default='reinforce', choices=('ddpg', 'td3', 'reinforce'),
                        help='learning algorithm')
    parser.add_argument('--lr', type=float, default=0.002,
                        help='learning rate (0.002: the paper\'s high-learning-rate study)')
    parser.add_argument('--steps', type=int, default=200000,
                        help='budget of env steps, evaluation steps included')
    parser.add_argument('--seed', type=int, default=0, help='seed of the run (and baseline)')
    parser.add_argument('--out', default='runs/demo',
                        help='output directory (its ctrlz/ and baseline/ are replaced)')
    parser.add_argument('--test', default=SUPERVISOR.test, choices=TESTS,
                        help="the supervisor's continual-improvement test")
    parser.add_argument('--threshold', type=float, default=SUPERVISOR.threshold,
                        help='revert when min rho < threshold (0: never)')
    parser.add_argument('--train-episodes', type=int, default=30, help='N (the paper: 30)')
    parser.add_argument('--eval-episodes', type=int, default=20, help='M (the paper: 20)')
    parser.add_argument('--hidden', type=int, nargs='+', default=None,
                        help="hidden layer widths; None: the trainer's (400 300 for td3/ddpg, "
                             '32 32 for reinforce)')
    parser.add_argument('--start-steps', type=int, default=None,
                        help="random-action warm-up steps; None: the trainer's (1000 here)")
    parser.add_argument('--baseline', action=argparse.BooleanOptionalAction, default=True,
                        help='also run the unaugmented baseline of the same seed')
    parser.add_argument('--keep-checkpoints', action='store_true',
                        help="keep the supervisor store's checkpoint blobs (megabytes each)")
    parser.add_argument('--window', type=int, default=10,
                        help='running-mean window of the plot, in episodes')
    args = parser.parse_args(argv)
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


def run_both(args, out: Path, domain: int):
    """:return: The Ctrl-Z run's and the baseline's results (None without a baseline), or
    None if a run failed."""
    supervisor = {'test': args.test, 'threshold': args.threshold,
                  'store_dir': str((out / 'ctrlz' / 'supervisor').resolve())}
    ctrlz = run_one('Ctrl-Z', out / 'ctrlz', '/demo', args.trainer, supervisor, domain,
                    args.steps)
    if not ctrlz.ok:
        return None
    if not args.baseline:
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
    b_ep = read_episodes(out / 'baseline' / 'episodes.csv') if baseline is not None else None
    png = out / 'demo.png'
    title = (f'{args.algo.upper()} on {args.env}, lr {args.lr:g}, seed {args.seed}: Ctrl-Z '
             f'({args.test}, threshold {args.threshold:g})'
             + (' vs baseline' if b_ep is not None else ''))
    demo_plot(png, title, c_ep, b_ep, args.window)
    c = summarize(c_ep)
    lines = summary_lines(title, c, ctrlz.wall_s)
    if b_ep is not None:
        lines += baseline_lines(c, summarize(b_ep), baseline.wall_s)
    lines += [f'plot     : {png}', f'runs     : {out / "ctrlz"}'
              + (f', {out / "baseline"}' if b_ep is not None else '')]
    text = '\n'.join(lines)
    print(text)
    (out / 'summary.txt').write_text(text.lstrip('\n') + '\n')
    return 0


if __name__ == '__main__':
    sys.exit(main())
