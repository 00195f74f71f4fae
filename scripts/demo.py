#!/usr/bin/env python3
"""The ctrlz demo (``make demo``): one supervised training run, live, then a plot and a summary.

It starts the trainer and the supervisor as two ROS 2 processes, exactly as ``ros2 run`` would
(the experiment runner's code: ``experiments/common.py``), in a ROS domain of its own with
localhost-only discovery, and shows one updating progress line (steps, steps/s, last return,
checkpoint, reverts) with the supervisor's decisions printed as they happen. At the end it writes
``<out>/demo.png`` (training-episode returns against total env steps, the mean of each
evaluation at its step, a vertical line at each revert) and prints a summary (reverts and their
targets, best checkpoint, mean lifetime return over training episodes, wall time). With
``--baseline`` (the default) it then runs the same seed unaugmented and adds it to both.

    make demo
    make demo DEMO_ARGS='--env Reacher-v5 --steps 20000 --no-baseline'
    bash scripts/with_env.sh .venv/bin/python scripts/demo.py --help
"""

import argparse
import math
from pathlib import Path
import re
import shutil
import sys
import time

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from experiments.common import (  # noqa: E402
    check_nodes_installed, check_trainer_params, DECISION_RE, evaluation_points,
    install_signal_handlers,
    log_tail, DomainPool, read_episodes, revert_points, run_pair, running_mean, stop_all, TESTS,
    thread_env,
)

PROGRESS_RE = re.compile(r'step (\d+)/(\d+) .*?\| (\d+(?:\.\d+)?) steps/s')


class Tail:
    """New complete lines of a growing file."""

    def __init__(self, path: Path):
        self.path, self.offset, self.partial = Path(path), 0, b''

    def lines(self):
        try:
            with open(self.path, 'rb') as f:
                f.seek(self.offset)
                data = f.read()
        except OSError:
            return []
        self.offset += len(data)
        data = self.partial + data
        *complete, self.partial = data.split(b'\n')
        return [line.decode(errors='replace') for line in complete]


class Live:
    """The updating progress line of one run, and the supervisor's decisions as they come."""

    def __init__(self, label: str, run_dir: Path, total_steps: int, supervised: bool):
        self.label, self.run_dir, self.total = label, Path(run_dir), total_steps
        self.tty = sys.stdout.isatty()
        self.trainer_log = Tail(self.run_dir / 'trainer.log')
        self.supervisor_log = Tail(self.run_dir / 'supervisor.log') if supervised else None
        self.csv = Tail(self.run_dir / 'episodes.csv')
        self.step = 0
        self.sps = None
        self.last_return = None
        self.checkpoint = None
        self.reverts = 0
        self.t0 = time.monotonic()
        self.last_print = 0.0
        self.width = shutil.get_terminal_size((100, 20)).columns

    def _event(self, text: str):
        """A line of its own, above the progress line."""
        if self.tty:
            sys.stdout.write('\r' + ' ' * (self.width - 1) + '\r')
        print(text, flush=True)

    def tick(self):
        # The supervisor first: its decision comes before the revert the trainer applies.
        if self.supervisor_log is not None:
            for line in self.supervisor_log.lines():
                m = DECISION_RE.search(line)
                if m:
                    cp, summary, reason, target = m.groups()
                    if target is not None:
                        self._event(f'  supervisor: checkpoint {cp} ({summary}): {reason} '
                                    f'-> REVERT to checkpoint {target}')
                    else:
                        self._event(f'  supervisor: checkpoint {cp} ({summary}): {reason}')
                elif '[ERROR]' in line or 'failed' in line:
                    self._event('  supervisor: ' + line.split(']: ', 1)[-1])
        for line in self.csv.lines():
            parts = line.split(',')
            if len(parts) != 7 or parts[2] not in ('train', 'eval'):
                continue
            try:
                step, phase, ret, length, cp, reverted = (int(parts[0]), parts[2], float(parts[3]),
                                                          int(parts[4]), int(parts[5]),
                                                          int(parts[6]))
            except ValueError:
                continue
            self.step = max(self.step, step)
            self.checkpoint = cp if cp >= 0 else None
            if phase == 'train':
                self.last_return = ret
            if reverted:
                self.reverts += 1
                self._event(f'  trainer: revert applied at step {step - length}: '
                            f'back to checkpoint {cp}')
        for line in self.trainer_log.lines():
            m = PROGRESS_RE.search(line)
            if m:
                self.step = max(self.step, int(m.group(1)))
                self.sps = float(m.group(3))
            elif '[ERROR]' in line or '[FATAL]' in line:
                self._event('  trainer: ' + line.split(']: ', 1)[-1])
        self._show()

    def _show(self, final: bool = False):
        elapsed = time.monotonic() - self.t0
        sps = self.sps if self.sps is not None else (self.step / elapsed if elapsed > 0 else 0)
        text = (f'{self.label}: step {self.step}/{self.total} '
                f'({100 * self.step / max(1, self.total):.0f}%) | {sps:.0f} steps/s | last return '
                + ('-' if self.last_return is None else f'{self.last_return:.1f}')
                + ' | checkpoint ' + ('-' if self.checkpoint is None else str(self.checkpoint))
                + f' | reverts {self.reverts} | {elapsed:.0f} s')
        if self.tty:
            sys.stdout.write('\r' + text[:self.width - 1].ljust(self.width - 1))
            if final:
                sys.stdout.write('\n')
            sys.stdout.flush()
        elif final or time.monotonic() - self.last_print >= 10.0:
            self.last_print = time.monotonic()
            print(text, flush=True)

    def finish(self):
        self.tick()
        self._show(final=True)


def run_one(label, run_dir: Path, namespace, trainer, supervisor, domain, total):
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


def summarize(ep):
    train = ep.train
    steps, means, ids = evaluation_points(ep)
    best = None
    if len(means):
        # the highest mean; ties to the newest, as the supervisor breaks them
        i = int(max(range(len(means)), key=lambda k: (means[k], ids[k])))
        best = (int(ids[i]), float(means[i]), int(steps[i]))
    return {
        'steps': int(ep.env_step[-1]) if len(ep) else 0,
        'eval_steps': int(ep.length[~train].sum()),
        'train_episodes': int(train.sum()),
        'lifetime': float(ep.ret[train].mean()) if train.any() else math.nan,
        'evaluations': len(means),
        'reverts': revert_points(ep),
        'eval_means': dict(zip(ids.tolist(), means.tolist())),
        'best': best,
    }


def plot(path: Path, title: str, ctrlz_ep, baseline_ep, window: int):
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(9, 4.8))
    series = [('Ctrl-Z', ctrlz_ep, 'tab:blue')]
    if baseline_ep is not None:
        series.append(('baseline', baseline_ep, 'black'))
    for name, ep, color in series:
        t = ep.train
        if t.any():
            ax.plot(ep.env_step[t], ep.ret[t], '.', color=color, alpha=0.25, ms=3)
            ax.plot(ep.env_step[t], running_mean(ep.ret[t], window), color=color, lw=1.6,
                    label=f'{name}: training returns (running mean of {window})')
    steps, means, _ = evaluation_points(ctrlz_ep)
    if len(steps):
        ax.plot(steps, means, 'o', color='tab:orange', ms=5, mec='k', mew=0.5,
                label='Ctrl-Z: evaluation mean (no noise)')
    for k, (step, cp) in enumerate(revert_points(ctrlz_ep)):
        ax.axvline(step, color='tab:red', ls='--', lw=1, alpha=0.8,
                   label='revert' if k == 0 else None)
    ax.set_xlabel('total environment steps (evaluation steps included)')
    ax.set_ylabel('episode return')
    ax.set_title(title, fontsize=10)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc='best')
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def _dur(seconds: float) -> str:
    seconds = int(round(seconds))
    return f'{seconds // 60}m{seconds % 60:02d}s' if seconds >= 60 else f'{seconds}s'


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0],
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
    parser.add_argument('--test', default='mann_whitney', choices=TESTS,
                        help="the supervisor's continual-improvement test")
    parser.add_argument('--threshold', type=float, default=0.1,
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

    trainer = {'env': args.env, 'algo': args.algo, 'seed': args.seed,
               'total_steps': args.steps, 'lr': args.lr, 'train_episodes': args.train_episodes,
               'eval_episodes': args.eval_episodes, 'ctrlz': True, 'rolling': False,
               'perturb_seed': -1, 'progress_period_s': 1.0}
    if args.hidden:
        trainer['reinforce_hidden' if args.algo == 'reinforce' else 'hidden'] = args.hidden
    if args.start_steps is not None:
        trainer['start_steps'] = args.start_steps
    try:
        check_trainer_params(trainer)
        if not 0.0 <= args.threshold <= 1.0:
            raise ValueError('--threshold must be in [0, 1]')
    except (ValueError, TypeError) as exc:
        parser.error(str(exc))
    try:  # the nodes must be installed before anything starts
        check_nodes_installed()
    except (LookupError, OSError) as exc:
        print(f'demo: {exc}', file=sys.stderr)
        return 2

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    pool = DomainPool()  # held for the process's life: no grid beside it takes this id
    domain = pool.acquire()
    supervisor = {'test': args.test, 'threshold': args.threshold,
                  'store_dir': str((out / 'ctrlz' / 'supervisor').resolve())}
    install_signal_handlers()
    print(f'ctrlz demo: {args.algo} on {args.env}, lr {args.lr:g}, seed {args.seed}, '
          f'{args.steps} steps, N={args.train_episodes} train / M={args.eval_episodes} eval '
          f'episodes, {args.test} test at threshold {args.threshold:g} (ROS domain {domain}, '
          f'localhost only) -> {out}/', flush=True)
    try:
        ctrlz = run_one('Ctrl-Z', out / 'ctrlz', '/demo', trainer, supervisor, domain,
                        args.steps)
        if not ctrlz.ok:
            return 1
        baseline = None
        if not args.baseline and (out / 'baseline').exists():
            shutil.rmtree(out / 'baseline')  # not this demo's: do not leave it next to it
        if args.baseline:
            baseline = run_one('baseline', out / 'baseline', '/demo_baseline',
                               {**trainer, 'ctrlz': False}, None, domain, args.steps)
            if not baseline.ok:
                return 1
    except KeyboardInterrupt:
        print('\ninterrupted', file=sys.stderr)
        return 130
    finally:
        stop_all()

    if not args.keep_checkpoints:  # the evaluations stay in the store; the blobs are big
        for blobs in (out / 'ctrlz' / 'supervisor').glob('*/checkpoints'):
            shutil.rmtree(blobs, ignore_errors=True)
    c_ep = read_episodes(out / 'ctrlz' / 'episodes.csv')
    b_ep = read_episodes(out / 'baseline' / 'episodes.csv') if baseline is not None else None
    png = out / 'demo.png'
    title = (f'{args.algo.upper()} on {args.env}, lr {args.lr:g}, seed {args.seed}: Ctrl-Z '
             f'({args.test}, threshold {args.threshold:g})'
             + (' vs baseline' if b_ep is not None else ''))
    plot(png, title, c_ep, b_ep, args.window)

    c = summarize(c_ep)
    lines = ['', f'=== {title} ===',
             f'Ctrl-Z   : {c["steps"]} env steps ({c["eval_steps"]} in evaluation, '
             f'{100 * c["eval_steps"] / max(1, c["steps"]):.1f}%), {c["train_episodes"]} '
             f'training episodes, {c["evaluations"]} evaluations, wall {_dur(ctrlz.wall_s)}']
    if c['reverts']:
        targets = {}
        for _, cp in c['reverts']:
            targets[cp] = targets.get(cp, 0) + 1
        lines.append(f'  reverts  : {len(c["reverts"])}, to checkpoint(s) ' + ', '.join(
            f'{cp}' + (f' x{n}' if n > 1 else '') for cp, n in targets.items()))
        shown = 8
        for step, cp in c['reverts'][:shown]:
            mean = c['eval_means'].get(cp)
            lines.append(f'    at step {step:>7} -> checkpoint {cp}'
                         + (f' (evaluation mean {mean:.1f})' if mean is not None else ''))
        if len(c['reverts']) > shown:
            lines.append(f'    ... and {len(c["reverts"]) - shown} more (see demo.png)')
    else:
        lines.append('  reverts  : none')
    if c['best'] is not None:
        cp, mean, step = c['best']
        lines.append(f'  best checkpoint: {cp} (evaluation mean {mean:.1f}, at step {step})')
    lines.append(f'  mean lifetime return (training episodes): {c["lifetime"]:.2f}')
    if b_ep is not None:
        b = summarize(b_ep)
        lines += [f'baseline : {b["steps"]} env steps, {b["train_episodes"]} training episodes, '
                  f'wall {_dur(baseline.wall_s)}',
                  f'  mean lifetime return (training episodes): {b["lifetime"]:.2f}',
                  f'Ctrl-Z - baseline: {c["lifetime"] - b["lifetime"]:+.2f} mean lifetime return '
                  f'(one seed: an anecdote, not a result; see experiments/runner.py)']
    lines += [f'plot     : {png}', f'runs     : {out / "ctrlz"}'
              + (f', {out / "baseline"}' if b_ep is not None else '')]
    text = '\n'.join(lines)
    print(text)
    (out / 'summary.txt').write_text(text.lstrip('\n') + '\n')
    return 0


if __name__ == '__main__':
    sys.exit(main())
