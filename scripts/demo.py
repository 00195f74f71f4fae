"""The ctrlz demo (``make demo``): one supervised training run, live, then a plot and a summary.

By default it runs the setting where the committed evidence says Ctrl-Z helps: study (a)
(REINFORCE at lr 0.002 on InvertedPendulum-v5, 1M steps, N = 30, M = 20, Mann-Whitney at
threshold 0.05, decisions awaited), on the study's median seed, and compares it with the
committed baseline run of that seed; beside the one seed it prints the study's paired result over
all its seeds (computed from the committed runs in ``docs/results/threshold_sync/runs``).
``--preset recommended`` runs ours instead (``preset:=recommended`` on both nodes: rolling
evaluation, no evaluation episodes) and compares it with that preset's pre-registered
confirmation on the same setting (``docs/results/threshold_rec/runs``), seed for seed.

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
    make demo DEMO_ARGS='--preset recommended'
    make demo DEMO_ARGS='--env Reacher-v5 --steps 20000 --no-baseline'
    bash scripts/with_env.sh .venv/bin/python -m scripts.demo --help
"""

import argparse
from pathlib import Path
import shutil
import sys
from typing import Dict, List, Optional

from experiments.episodes import evaluations_published, read_episodes, summarize, Summary
from experiments.figures import demo_plot
from experiments.files import log_tail
from experiments.domains import DomainPool
from experiments.launch import check_nodes_installed, install_signal_handlers, stop_all
from experiments.live import Live
from experiments.pair import PairResult, run_pair, thread_env
from experiments.params import check_trainer_params
from agent_node.config import ALGORITHMS, PRESETS, TrainerConfig
from agent_node.config import preset_values as trainer_preset
from scripts.demo_study import (cell_variant, committed_baseline, in_study, median_seed,
                                 REPO, STUDIES, STUDY, STUDY_THRESHOLD, study_lines,
                                 study_results)
from ctrlz_ros.core.config import preset_values as supervisor_preset, problem, SupervisorConfig
from ctrlz_ros.core.statistics import TESTS

#: The supervisor's test is its config's default; the threshold is the study's (below).
SUPERVISOR = SupervisorConfig()
#: N and M are the trainer's defaults (stdlib config: no torch here).
TRAINER = TrainerConfig()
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


def summary_lines(title: str, c: Summary, wall_s: float,
                  rolling_checkpoints: Optional[int] = None) -> List[str]:
    """The Ctrl-Z run's part of the summary.

    :param rolling_checkpoints: Under rolling evaluation, the checkpoints judged on their
        training episodes (there are no evaluation episodes to count).
    """
    judged = (f'{rolling_checkpoints} checkpoints judged on their training episodes (rolling '
              'evaluation)' if rolling_checkpoints is not None
              else f'{c.evaluations} evaluations')
    lines = ['', f'=== {title} ===',
             f'Ctrl-Z   : {c.env_steps} env steps ({c.eval_steps} in evaluation, '
             f'{100 * c.eval_steps / max(1, c.env_steps):.1f}%), {c.train_episodes} '
             f'training episodes, {judged}, wall {_dur(wall_s)}']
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
    parser.add_argument('--preset', choices=[p for p in PRESETS if p != 'none'], default=None,
                        help='run this preset on both nodes (recommended: ours, rolling '
                             'evaluation, no evaluation episodes, compared with its committed '
                             "confirmation on study (a)); the flags below override it")
    parser.add_argument('--test', default=None, choices=TESTS,
                        help="the supervisor's continual-improvement test; default: the "
                             f"preset's, else the supervisor's ({SUPERVISOR.test})")
    parser.add_argument('--threshold', type=float, default=None,
                        help="revert when min rho < threshold (0: never); default: the preset's,"
                             f" else study (a)'s best ({STUDY_THRESHOLD:g}), not the "
                             f"supervisor's {SUPERVISOR.threshold:g}")
    parser.add_argument('--train-episodes', type=int, default=None,
                        help="N; default: the preset's, else the trainer's "
                             f'({TRAINER.train_episodes}; the paper: 30)')
    parser.add_argument('--eval-episodes', type=int, default=None,
                        help="M; default: the preset's, else the trainer's "
                             f'({TRAINER.eval_episodes}; the paper: 20)')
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
    supervisor_rows = supervisor_preset(args.preset) if args.preset else {}
    trainer_rows = trainer_preset(args.preset) if args.preset else {}
    for name, rows, fallback in (('test', supervisor_rows, SUPERVISOR.test),
                                 ('threshold', supervisor_rows, STUDY_THRESHOLD),
                                 ('train_episodes', trainer_rows, TRAINER.train_episodes),
                                 ('eval_episodes', trainer_rows, TRAINER.eval_episodes)):
        if getattr(args, name) is None:
            setattr(args, name, rows.get(name, fallback))
    args.rolling = bool(trainer_rows.get('rolling', False))
    args.variant = cell_variant(args.preset, args.rolling, args.threshold)
    args.study = STUDIES[args.preset] if in_study(args) else None
    # read once: the seed and the summary
    args.study_runs = study_results(args.study) if args.study else None
    if args.seed is None:
        res = args.study_runs
        args.seed = (median_seed(res, args.variant) if res is not None else None) or 0
    if args.baseline == 'committed' and not (args.study and committed_baseline(args)):
        args.baseline = 'run'  # the committed runs are another setting's: run it here
    args.trainer = {'env': args.env, 'algo': args.algo, 'seed': args.seed,
                    'total_steps': args.steps, 'lr': args.lr,
                    'train_episodes': args.train_episodes, 'eval_episodes': args.eval_episodes,
                    'ctrlz': True, 'perturb_seed': -1, 'progress_period_s': 1.0,
                    **({'preset': args.preset} if args.preset else {'rolling': False})}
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


def _protocol(args) -> str:
    """:return: The header's words for N, M, the test and the preset."""
    episodes = (f'N={args.train_episodes} train episodes, rolling evaluation on the last '
                f'M={args.eval_episodes} (no evaluation episodes)' if args.rolling
                else f'N={args.train_episodes} train / M={args.eval_episodes} eval episodes')
    return (f'{episodes}, {args.test} test at threshold {args.threshold:g}'
            + (f', preset:={args.preset}' if args.preset else ''))


def run_both(args, out: Path, domain: int):
    """:return: The Ctrl-Z run's and the baseline's results (None without a baseline), or
    None if a run failed."""
    supervisor = {'test': args.test, 'threshold': args.threshold,
                  'store_dir': str((out / 'ctrlz' / 'supervisor').resolve()),
                  **({'preset': args.preset} if args.preset else {})}
    ctrlz = run_one('Ctrl-Z', out / 'ctrlz', '/demo', args.trainer, supervisor, domain,
                    args.steps)
    if not ctrlz.ok:
        return None
    if args.baseline != 'run':
        if (out / 'baseline').exists():
            shutil.rmtree(out / 'baseline')  # not this demo's: do not leave it next to it
        return ctrlz, None
    # the grids' baseline: the same trainer unsupervised, without the preset
    plain = {k: v for k, v in args.trainer.items() if k != 'preset'}
    baseline = run_one('baseline', out / 'baseline', '/demo_baseline',
                       {**plain, 'ctrlz': False}, None, domain, args.steps)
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
          f'{args.steps} steps, {_protocol(args)} (ROS domain {domain}, localhost only) '
          f'-> {out}/', flush=True)
    if args.study:
        print(f'  the setting of {args.study.title}, where the committed evidence says Ctrl-Z '
              f"helps per episode; seed {args.seed}: the study's median seed unless --seed was "
              'given;'
              ' baseline: ' + ('the committed run of that seed' if args.baseline == 'committed'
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
        b_dir = committed_baseline(args).parent
        b_ep, origin = read_episodes(b_dir / 'episodes.csv'), \
            f'the committed run of {args.study.title} ({b_dir.relative_to(REPO)})'
    png = out / 'demo.png'
    setting = f'{args.algo.upper()} on {args.env}, lr {args.lr:g}, seed {args.seed}'
    method = (f'Ctrl-Z ({args.test}, threshold {args.threshold:g}'
              + (f', preset:={args.preset}' if args.preset else '') + ')'
              + (' vs baseline' if b_ep is not None else ''))
    title = f'{setting}: {method}'
    demo_plot(png, f'{setting}:\n{method}', c_ep, b_ep, args.window,  # two lines: it fits
              'baseline (committed run)' if args.baseline == 'committed' else 'baseline')
    c = summarize(c_ep)
    lines = summary_lines(title, c, ctrlz.wall_s,
                          evaluations_published(c_ep, args.eval_episodes) if args.rolling
                          else None)
    if b_ep is not None:
        lines += baseline_lines(c, summarize(b_ep), origin)
    if args.study_runs is not None:
        lines += study_lines(args.study_runs, args.study, args.variant, args.seed)
    lines += [f'plot     : {png}', f'runs     : {out / "ctrlz"}'
              + (f', {b_dir}' if b_dir is not None else '')]
    text = '\n'.join(lines)
    print(text)
    (out / 'summary.txt').write_text(text.lstrip('\n') + '\n')
    return 0


if __name__ == '__main__':
    sys.exit(main())
