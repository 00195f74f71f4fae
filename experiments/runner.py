#!/usr/bin/env python3
"""The ctrlz experiment runner: a grid of trainer/supervisor runs, and the report on them.

Usage (inside the environment: ``bash scripts/with_env.sh .venv/bin/python ...``)::

    python experiments/runner.py run GRID.json --out DIR [--jobs N] [--steps S] [--dry-run]
    python experiments/runner.py report DIR [--out REPORT_DIR]

``run`` starts every run of the grid (envs x algos x seeds x variants) as two ROS 2 processes,
the trainer and, except for the baseline, a supervisor, in a ROS domain of the pair's own, up
to ``--jobs`` pairs at a time. Each run lives in ``DIR/<env>/<algo>/<variant>/seed<k>/`` with
the trainer's ``episodes.csv`` and ``config.json``, ``trainer.log``, ``supervisor.log``, the
supervisor's store (``supervisor/``; the checkpoint blobs are deleted once the run is done
unless ``--keep-checkpoints``), ``run.json`` (what was started) and ``done.json`` (written
atomically only when the trainer exited 0). A rerun skips runs with ``done.json`` and deletes
and restarts the others. ``report`` reads the finished runs and writes plots, ``runs.csv``,
``episodes_tidy.csv`` and ``results.md`` (see :func:`cmd_report`).

A grid file (JSON)::

    {
      "name": "high_lr",                            # optional
      "envs": ["InvertedPendulum-v5", "Reacher-v5"],
      "algos": ["ddpg"],
      "seeds": [0, 1, 2, 3, 4],                     # or a count: 5 means 0..4
      "variants": ["baseline", "ctrlz-mann_whitney", "ctrlz-mean", "ctrlz-rolling",
                   "ctrlz-mann_whitney@0.05"],      # @t: threshold t (default 0.1)
      "perturb": false,                             # true: perturb_seed = seed
      "trainer": {"total_steps": 20000, "lr": 0.002, "train_episodes": 30,
                  "eval_episodes": 20},             # any TrainerConfig field
      "per_env": {"Reacher-v5": {"total_steps": 50000}},   # optional overrides
      "per_algo": {"reinforce": {"lr": 0.002}},            # optional overrides
      "per_variant": {"ctrlz-mann_whitney:paper": {         # optional overrides by variant
          "trainer": {"eval_actions": "deterministic"}, "supervisor": {}}},
      "supervisor": {"history": "all"}              # optional extra supervisor parameters
    }

Variants: ``baseline`` (trainer ``ctrlz:=false``, no supervisor); ``ctrlz-mann_whitney``,
``ctrlz-gaussian``, ``ctrlz-mean`` (trainer + supervisor with that test); ``ctrlz-rolling``
(trainer ``rolling:=true`` + Mann-Whitney supervisor; ``ctrlz-rolling-<test>`` for another
test); any of them with ``@<threshold>``.

Each node process gets ``OMP_NUM_THREADS=1`` unless the caller set it (see
:func:`experiments.common.thread_env`). A Ctrl-Z run whose supervisor judged none of the
trainer's evaluations (a run shorter than DDS discovery) counts as failed, not as a run
without reverts.

The statistics are rliable's definitions (Agarwal et al. 2021) in numpy, seeded: rliable 1.2.0
resolves with pip next to this environment's pins but its ``arch`` 7.2.0 does not import with
the pandas 3 it brings, and it would add pandas, statsmodels, arch and seaborn. Checked against
rliable (with pandas 2.3) on random data: identical point estimates, CIs within Monte Carlo
error.
"""

import argparse
import concurrent.futures as cf
import csv
import datetime
import json
import math
import os
from pathlib import Path
import re
import shutil
import sys
import threading
import time
import traceback
import warnings
from typing import Dict, List, Optional, Sequence, Tuple
import zlib

import numpy as np

if __package__ in (None, ''):  # run as a script: make `experiments` importable
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from experiments.common import (  # noqa: E402
    atomic_write_json, check_nodes_installed, check_trainer_params, DOMAIN_RANGE, DomainPool,
    install_signal_handlers, log_tail, namespace_for, parse_variant, read_episodes, run_pair,
    running_mean, stop_all, supervisor_command, supervisor_decisions, thread_env,
    trainer_command, Variant,
)

#: Trainer parameters the runner sets itself (from the grid's axes and the run directory).
RUNNER_TRAINER_KEYS = ('env', 'algo', 'seed', 'ctrlz', 'rolling', 'perturb_seed', 'output_dir')
#: Supervisor parameters the runner sets itself (from the variant and the run directory).
RUNNER_SUPERVISOR_KEYS = ('trainers', 'test', 'threshold', 'store_dir')
GRID_KEYS = ('name', 'description', 'envs', 'algos', 'seeds', 'variants', 'perturb', 'trainer',
             'per_env', 'per_algo', 'per_variant', 'supervisor', 'notes')


# =========================================================================================
# the grid
# =========================================================================================

class GridError(ValueError):
    """A grid file that cannot be run, with the reason."""


class RunSpec:
    """One run of the grid: what to start, and where its files go."""

    def __init__(self, env: str, algo: str, variant: Variant, seed: int, trainer: Dict,
                 supervisor: Optional[Dict]):
        self.env, self.algo, self.variant, self.seed = env, algo, variant, seed
        self.trainer, self.supervisor = trainer, supervisor

    @property
    def rel_dir(self) -> Path:
        return Path(self.env.replace('/', '_')) / self.algo / self.variant.name / f'seed{self.seed}'

    @property
    def label(self) -> str:
        return str(self.rel_dir)

    @property
    def namespace(self) -> str:
        return namespace_for('ctrlz', self.env, self.algo, self.variant.name, f's{self.seed}')

    def to_dict(self) -> Dict:
        """:return: What identifies the run (paths excluded: a moved directory still resumes)."""
        return {'env': self.env, 'algo': self.algo, 'variant': self.variant.name,
                'seed': self.seed, 'threshold': self.variant.threshold,
                'test': self.variant.test, 'rolling': self.variant.rolling,
                'trainer': self.trainer, 'supervisor': self.supervisor}


def _as_list(grid: Dict, key: str) -> List:
    value = grid.get(key)
    if isinstance(value, str):
        value = [value]
    if not isinstance(value, list) or not value:
        raise GridError(f'"{key}" must be a non-empty list')
    return value


def load_grid(path: Path, steps: Optional[int] = None) -> Tuple[Dict, List[RunSpec]]:
    """
    Read a grid file and expand it into runs, ordered seed-major (all methods of seed 0
    first), so that a partial grid already compares every method on the same seeds.

    :param steps: Overrides ``total_steps`` of every run (``--steps``).
    :raises GridError: On anything that would make a run fail to start.
    """
    try:
        grid = json.loads(Path(path).read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise GridError(f'cannot read grid {path}: {exc}') from None
    if not isinstance(grid, dict):
        raise GridError('a grid file is a JSON object')
    unknown = sorted(set(grid) - set(GRID_KEYS))
    if unknown:
        raise GridError(f'unknown grid key(s): {", ".join(unknown)} (known: {", ".join(GRID_KEYS)})')
    envs = _as_list(grid, 'envs')
    algos = _as_list(grid, 'algos')
    seeds = grid.get('seeds')
    if isinstance(seeds, int) and not isinstance(seeds, bool):
        seeds = list(range(seeds))
    if not isinstance(seeds, list) or not seeds or not all(
            isinstance(s, int) and not isinstance(s, bool) and s >= 0 for s in seeds):
        raise GridError('"seeds" must be a count or a non-empty list of integers >= 0')
    if len(set(seeds)) != len(seeds):
        raise GridError('"seeds" has duplicates')
    try:
        variants = [parse_variant(v) for v in _as_list(grid, 'variants')]
    except ValueError as exc:
        raise GridError(str(exc)) from None
    if len({v.name for v in variants}) != len(variants):
        raise GridError('"variants" has duplicates')
    perturb = grid.get('perturb', False)
    if not isinstance(perturb, bool):
        raise GridError('"perturb" must be true or false')
    base = grid.get('trainer', {})
    per_env = grid.get('per_env', {})
    per_algo = grid.get('per_algo', {})
    extra_sup = grid.get('supervisor', {})
    for name, value in (('trainer', base), ('per_env', per_env), ('per_algo', per_algo),
                        ('supervisor', extra_sup)):
        if not isinstance(value, dict):
            raise GridError(f'"{name}" must be an object')
    for name, over in (('per_env', per_env), ('per_algo', per_algo)):
        axis = envs if name == 'per_env' else algos
        for key, value in over.items():
            if key not in axis:
                raise GridError(f'"{name}" names {key!r}, which is not in the grid')
            if not isinstance(value, dict):
                raise GridError(f'"{name}"[{key!r}] must be an object')
    per_variant = grid.get('per_variant', {})
    if not isinstance(per_variant, dict):
        raise GridError('"per_variant" must be an object')
    names_in_grid = {v.name for v in variants}
    for key, value in per_variant.items():
        if key not in names_in_grid:
            raise GridError(f'"per_variant" names {key!r}, which is not in the grid')
        if not isinstance(value, dict) or set(value) - {'trainer', 'supervisor'} or not all(
                isinstance(part, dict) for part in value.values()):
            raise GridError(f'"per_variant"[{key!r}] must be an object with "trainer" and/or '
                            '"supervisor" objects')
    variant_trainer = {k: v.get('trainer', {}) for k, v in per_variant.items()}
    variant_sup = {k: v.get('supervisor', {}) for k, v in per_variant.items()}
    for params in [base, *per_env.values(), *per_algo.values(), *variant_trainer.values()]:
        taken = sorted(set(params) & set(RUNNER_TRAINER_KEYS))
        if taken:
            raise GridError(f'trainer parameter(s) {", ".join(taken)} are set by the runner '
                            '(use the grid axes, "perturb" and --out)')
    taken = sorted(set(extra_sup).union(*variant_sup.values()) & set(RUNNER_SUPERVISOR_KEYS))
    if taken:
        raise GridError(f'supervisor parameter(s) {", ".join(taken)} are set by the runner '
                        '(use the variant names)')
    if steps is not None and steps < 1:
        raise GridError('--steps must be >= 1')

    runs = []
    checked = set()
    for seed in seeds:
        for env in envs:
            for algo in algos:
                for variant in variants:
                    trainer = {'progress_period_s': 5.0, **base, **per_env.get(env, {}),
                               **per_algo.get(algo, {}), **variant_trainer.get(variant.name, {})}
                    if steps is not None:
                        trainer['total_steps'] = steps
                    trainer.update({'env': env, 'algo': algo, 'seed': seed,
                                    'perturb_seed': seed if perturb else -1,
                                    **variant.trainer_params()})
                    key = json.dumps(trainer, sort_keys=True)
                    if key not in checked:
                        try:
                            check_trainer_params(trainer)
                        except (ValueError, TypeError) as exc:
                            raise GridError(f'{env}/{algo}/{variant.name}: {exc}') from None
                        checked.add(key)
                    sup = variant.supervisor_params()
                    if sup is not None:
                        sup = {**extra_sup, **variant_sup.get(variant.name, {}), **sup}
                    runs.append(RunSpec(env, algo, variant, seed, trainer, sup))
    return grid, runs


# =========================================================================================
# running
# =========================================================================================

class Console:
    """Thread-safe, timestamped progress lines."""

    def __init__(self):
        self._lock = threading.Lock()
        self.t0 = time.monotonic()

    def say(self, text: str) -> None:
        with self._lock:
            print(f'[{_hms(time.monotonic() - self.t0)}] {text}', flush=True)


def _hms(seconds: float) -> str:
    if seconds is None or not math.isfinite(seconds):
        return '?'
    seconds = int(round(seconds))
    return f'{seconds // 3600}:{seconds // 60 % 60:02d}:{seconds % 60:02d}'


def read_done(run_dir: Path) -> Optional[Dict]:
    """:return: The run's done.json, or None when absent or unreadable (an unfinished run)."""
    try:
        done = json.loads((run_dir / 'done.json').read_text())
    except (OSError, ValueError):
        return None
    return done if isinstance(done, dict) and 'spec' in done else None


#: The trainer's log line for each evaluation it publishes.
PUBLISHED_RE = re.compile(r'checkpoint \d+ at step \d+: evaluation')


def run_stats(run_dir: Path) -> Dict:
    """:return: Counts from a finished run's files: episodes, steps, reverts, returns."""
    ep = read_episodes(run_dir / 'episodes.csv')
    train = ep.train
    decisions = supervisor_decisions(_read(run_dir / 'supervisor.log'))
    published = len(PUBLISHED_RE.findall(_read(run_dir / 'trainer.log')))
    return {
        'episodes': int(len(ep)),
        'train_episodes': int(train.sum()),
        'eval_episodes': int((~train).sum()),
        'env_steps': int(ep.env_step[-1]) if len(ep) else 0,
        'eval_steps': int(ep.length[~train].sum()),
        'reverts': int(ep.reverted.sum()),
        'evaluations_published': published,
        'evaluations_judged': len(decisions),
        'revert_requests': sum(1 for d in decisions if d['revert_to'] is not None),
        'mean_lifetime_return': float(ep.ret[train].mean()) if train.any() else None,
    }


def _read(path: Path) -> str:
    try:
        return Path(path).read_text(errors='replace')
    except OSError:
        return ''


def execute_run(spec: RunSpec, out: Path, pool: DomainPool, stop: threading.Event,
                console: Console, timeout_s: float = 0.0, keep_checkpoints: bool = False,
                extra_env: Optional[Dict[str, str]] = None) -> Tuple[bool, str]:
    """
    Run one grid entry from scratch and write its done.json if the trainer finished.

    :return: ``(ok, a one-line summary or the failure with log tails)``.
    """
    if stop.is_set():
        return False, f'FAILED {spec.label}: interrupted before it started'
    run_dir = (out / spec.rel_dir).resolve()
    if run_dir.exists():
        shutil.rmtree(run_dir)
    run_dir.mkdir(parents=True)
    trainer = {**spec.trainer, 'output_dir': str(run_dir)}
    supervisor = None
    if spec.supervisor is not None:
        supervisor = {**spec.supervisor, 'store_dir': str(run_dir / 'supervisor')}
    domain = pool.acquire()
    try:
        commands = {'trainer': trainer_command(spec.namespace, trainer)}
        if supervisor is not None:
            commands['supervisor'] = supervisor_command(
                {'trainers': [spec.namespace], **supervisor})
        atomic_write_json(run_dir / 'run.json', {
            'spec': spec.to_dict(), 'namespace': spec.namespace, 'domain': domain,
            'commands': commands, 'env': extra_env or {}, 'started_at': _now()})
        console.say(f'start  {spec.label} (domain {domain})')
        result = run_pair(run_dir, spec.namespace, trainer, supervisor, domain,
                          stop_event=stop, timeout_s=timeout_s, extra_env=extra_env)
    finally:
        pool.release(domain)
    error = result.error
    stats = None
    if result.ok:
        stats = run_stats(run_dir)
        if stats['episodes'] == 0:
            error = 'trainer exited 0 but recorded no episodes'
        elif not (run_dir / 'config.json').exists():
            error = 'trainer exited 0 but wrote no config.json'
        elif (spec.supervisor is not None and stats['evaluations_published'] > 0
              and stats['evaluations_judged'] == 0):
            # Not a Ctrl-Z run at all: the trainer finished before the supervisor discovered
            # it (a run of well under a second), or the supervisor never got the messages.
            error = (f'the supervisor judged none of the {stats["evaluations_published"]} '
                     'evaluations published (run too short for DDS discovery?)')
    if error is not None:
        text = f'FAILED {spec.label} after {result.wall_s:.1f} s: {error}'
        if error != 'interrupted':
            text += f'\n--- {run_dir / "trainer.log"} (tail) ---\n' + log_tail(
                run_dir / 'trainer.log', 25)
            if supervisor is not None and (result.supervisor_rc not in (0, None)
                                           or 'supervisor' in error):
                text += f'\n--- {run_dir / "supervisor.log"} (tail) ---\n' + log_tail(
                    run_dir / 'supervisor.log', 15)
        return False, text
    if not keep_checkpoints:
        for blobs in (run_dir / 'supervisor').glob('*/checkpoints'):
            shutil.rmtree(blobs, ignore_errors=True)
    done = {'spec': spec.to_dict(), 'trainer_exit': result.trainer_rc,
            'supervisor_exit': result.supervisor_rc, 'wall_s': round(result.wall_s, 3),
            'domain': domain, 'finished_at': _now(), **stats}
    atomic_write_json(run_dir / 'done.json', done)
    mlr = stats['mean_lifetime_return']
    text = (f'done   {spec.label} in {result.wall_s:.1f} s: {stats["env_steps"]} steps, '
            f'mean lifetime return {mlr:.2f}' if mlr is not None else
            f'done   {spec.label} in {result.wall_s:.1f} s: {stats["env_steps"]} steps')
    if spec.supervisor is not None:
        text += (f', {stats["reverts"]} revert(s) applied, {stats["eval_steps"]} eval steps')
    if result.supervisor_rc not in (0, None):
        text += f' (warning: supervisor exited with {result.supervisor_rc} when stopped)'
    return True, text


def _now() -> str:
    return datetime.datetime.now().astimezone().isoformat(timespec='seconds')


def _parse_domains(text: str) -> Tuple[int, int]:
    try:
        low, high = (int(x) for x in text.split('-'))
    except ValueError:
        raise argparse.ArgumentTypeError(f'expected LOW-HIGH, got {text!r}') from None
    return low, high


def cmd_run(args) -> int:
    """The ``run`` command. :return: 0, 1 if any run failed, 2 on a bad grid, 130 on Ctrl-C."""
    console = Console()
    try:
        grid, runs = load_grid(args.grid, steps=args.steps)
    except GridError as exc:
        print(f'runner: {exc}', file=sys.stderr)
        return 2
    try:  # the nodes must be installed before anything starts
        check_nodes_installed()
    except (LookupError, OSError) as exc:
        print(f'runner: {exc}', file=sys.stderr)
        return 2
    out = Path(args.out)
    todo, skipped, changed = [], [], []
    for spec in runs:
        done = read_done(out / spec.rel_dir)
        if done is None:
            todo.append(spec)
        elif json.loads(json.dumps(done['spec'])) == json.loads(json.dumps(spec.to_dict())):
            skipped.append(spec)
        else:
            changed.append(spec)
    if changed and not args.rerun_changed:
        print(f'runner: {len(changed)} finished run(s) in {out} were made with other settings '
              f'than {args.grid} now asks for, e.g. {changed[0].label}; use another --out, or '
              '--rerun-changed to redo them', file=sys.stderr)
        return 2
    todo += changed
    if args.dry_run:
        for spec in todo:
            print(f'{spec.label}: ' + ' '.join(trainer_command(spec.namespace, spec.trainer)))
        print(f'{len(runs)} runs: {len(skipped)} done, {len(todo)} to run')
        return 0
    out.mkdir(parents=True, exist_ok=True)
    shutil.copyfile(args.grid, out / 'grid.json')  # the grid of the latest invocation
    pool = DomainPool(*args.domains)
    jobs = max(1, min(args.jobs or os.cpu_count() or 1, len(pool), max(1, len(todo))))
    console.say(f'{grid.get("name", Path(args.grid).stem)}: {len(runs)} runs, {len(skipped)} '
                f'already done, {len(todo)} to run, {jobs} at a time -> {out}')
    stop = threading.Event()
    failed: List[str] = []
    finished = 0
    install_signal_handlers()
    executor = cf.ThreadPoolExecutor(max_workers=jobs, thread_name_prefix='run')
    try:
        threads = thread_env()
        futures = {executor.submit(execute_run, spec, out, pool, stop, console, args.timeout,
                                   args.keep_checkpoints, threads): spec for spec in todo}
        pending = set(futures)
        last_status = time.monotonic()
        t0 = time.monotonic()
        while pending:
            done_now, pending = cf.wait(pending, timeout=1.0,
                                        return_when=cf.FIRST_COMPLETED)
            for future in done_now:
                spec = futures[future]
                try:
                    ok, text = future.result()
                except Exception:  # a bug in the runner itself: report, keep going
                    ok, text = False, f'FAILED {spec.label}: runner error\n{traceback.format_exc()}'
                console.say(text)
                finished += 1
                if not ok:
                    failed.append(spec.label)
            if time.monotonic() - last_status >= args.status_period or (done_now and not pending):
                last_status = time.monotonic()
                elapsed = time.monotonic() - t0
                left = len(todo) - finished
                eta = elapsed / finished * left if finished else float('nan')
                running = sum(1 for f in pending if f.running())
                console.say(f'progress: {len(skipped) + finished - len(failed)}/{len(runs)} runs '
                            f'done ({len(skipped)} skipped, {len(failed)} failed, {running} '
                            f'running), elapsed {_hms(elapsed)}, ETA {_hms(eta)}')
    except KeyboardInterrupt:
        console.say('interrupted: stopping every run (unfinished runs restart next time)')
        stop.set()
        executor.shutdown(wait=False, cancel_futures=True)
        stop_all()
        executor.shutdown(wait=True)
        return 130
    finally:
        stop.set()
        executor.shutdown(wait=True)
        stop_all()
    if failed:
        console.say(f'{len(failed)} run(s) failed: ' + ', '.join(failed))
        return 1
    console.say(f'all {len(runs)} runs done; report: python experiments/runner.py report {out}')
    return 0


# =========================================================================================
# statistics (rliable's definitions, in numpy)
# =========================================================================================

def _rng(seed: int, *key) -> np.random.Generator:
    """A generator for one quantity: the same CI whatever else the report computes."""
    return np.random.default_rng([seed, zlib.crc32(json.dumps(key, default=str).encode())])


def probability_of_improvement(x: np.ndarray, y: np.ndarray) -> float:
    """P(X > Y) + 0.5 P(X = Y) over all pairs of a run of X and a run of Y (rliable)."""
    x, y = np.asarray(x, float), np.asarray(y, float)
    gt = (x[:, None] > y[None, :]).mean()
    eq = (x[:, None] == y[None, :]).mean()
    return float(gt + 0.5 * eq)


def _percentile_ci(samples: np.ndarray, alpha: float = 0.05) -> Tuple[float, float]:
    lo, hi = np.percentile(samples, [100 * alpha / 2, 100 * (1 - alpha / 2)])
    return float(lo), float(hi)


def bootstrap_mean(scores: Sequence[np.ndarray], reps: int, rng: np.random.Generator,
                   alpha: float = 0.05) -> Tuple[float, float, float]:
    """
    Mean score over tasks of the per-task mean over runs, with a stratified-bootstrap
    percentile CI: each replicate resamples the runs of every task (env) with replacement,
    within the task (rliable's StratifiedBootstrap). One task: the plain bootstrap over seeds.

    :param scores: One array of run scores per task.
    :return: ``(point, low, high)``.
    """
    point = float(np.mean([np.mean(s) for s in scores]))
    reps_means = np.zeros(reps)
    for s in scores:
        s = np.asarray(s, float)
        idx = rng.integers(0, len(s), size=(reps, len(s)))
        reps_means += s[idx].mean(axis=1)
    lo, hi = _percentile_ci(reps_means / len(scores), alpha)
    return point, lo, hi


def bootstrap_difference(x: np.ndarray, y: np.ndarray, reps: int, rng: np.random.Generator,
                         alpha: float = 0.05) -> Tuple[float, float, float]:
    """:return: ``mean(x) - mean(y)`` with a bootstrap CI (independent resampling of each)."""
    x, y = np.asarray(x, float), np.asarray(y, float)
    bx = x[rng.integers(0, len(x), size=(reps, len(x)))].mean(axis=1)
    by = y[rng.integers(0, len(y), size=(reps, len(y)))].mean(axis=1)
    lo, hi = _percentile_ci(bx - by, alpha)
    return float(x.mean() - y.mean()), lo, hi


def bootstrap_poi(pairs: Sequence[Tuple[np.ndarray, np.ndarray]], reps: int,
                  rng: np.random.Generator, alpha: float = 0.05) -> Tuple[float, float, float]:
    """
    Probability of improvement of X over Y averaged over tasks, with rliable's CI: each
    replicate resamples X's runs and Y's runs independently within every task
    (StratifiedIndependentBootstrap), percentile interval.

    :param pairs: ``(x_runs, y_runs)`` per task.
    :return: ``(point, low, high)``.
    """
    point = float(np.mean([probability_of_improvement(x, y) for x, y in pairs]))
    total = np.zeros(reps)
    for x, y in pairs:
        x, y = np.asarray(x, float), np.asarray(y, float)
        chunk = max(1, int(2e7 // max(1, len(x) * len(y))))
        for start in range(0, reps, chunk):
            n = min(chunk, reps - start)
            xs = x[rng.integers(0, len(x), size=(n, len(x)))][:, :, None]
            ys = y[rng.integers(0, len(y), size=(n, len(y)))][:, None, :]
            total[start:start + n] += ((xs > ys).mean(axis=(1, 2))
                                       + 0.5 * (xs == ys).mean(axis=(1, 2)))
    lo, hi = _percentile_ci(total / len(pairs), alpha)
    return point, lo, hi


# =========================================================================================
# the report
# =========================================================================================

class Run:
    """A finished run as the report sees it."""

    def __init__(self, run_dir: Path, done: Dict):
        spec = done['spec']
        self.dir = run_dir
        self.env, self.algo, self.variant = spec['env'], spec['algo'], spec['variant']
        self.seed = int(spec['seed'])
        self.threshold = spec.get('threshold')
        self.family = self.variant.split('@')[0]
        self.done = done
        self.episodes = read_episodes(run_dir / 'episodes.csv')
        ep = self.episodes
        train = ep.train
        self.train_steps = ep.env_step[train]
        self.train_returns = ep.ret[train]
        self.lifetime = float(self.train_returns.mean()) if train.any() else math.nan
        self.eval_steps = int(ep.length[~train].sum())
        try:  # the trainer's resolved config: the budget in force
            config = json.loads((run_dir / 'config.json').read_text())
        except (OSError, ValueError):
            config = {}
        if isinstance(config.get('config'), dict):  # {"config": resolved, "base_config": ...}
            config = config['config']
        self.lr = config.get('lr', spec['trainer'].get('lr'))
        self.total_steps = int(config.get('total_steps') or spec['trainer'].get('total_steps')
                               or (ep.env_step[-1] if len(ep) else 0))
        self.reverts = int(ep.reverted.sum())
        self.wall_s = float(done.get('wall_s', math.nan))

    @property
    def key(self):
        return self.env, self.algo, self.variant


def load_runs(out: Path) -> Tuple[List['Run'], List[str]]:
    """:return: The finished runs under ``out`` and the directories of unfinished ones."""
    runs, unfinished = [], []
    for seed_dir in sorted(p for p in Path(out).rglob('seed*') if p.is_dir()):
        if not (seed_dir / 'run.json').exists() and not (seed_dir / 'done.json').exists():
            continue
        done = read_done(seed_dir)
        if done is None:
            unfinished.append(str(seed_dir.relative_to(out)))
            continue
        run = Run(seed_dir, done)
        if math.isnan(run.lifetime):
            unfinished.append(str(seed_dir.relative_to(out)) + ' (no training episodes)')
            continue
        runs.append(run)
    return runs, unfinished


def variant_order(names) -> List[str]:
    """Baseline first, then by family (grid-like order) and threshold."""
    def key(name):
        if name == 'baseline':
            return (0, '', 0.0)
        v = parse_variant(name)
        return (1, v.family, v.threshold)
    return sorted(set(names), key=key)


def _colors(variants: Sequence[str]) -> Dict[str, str]:
    import matplotlib
    cmap = matplotlib.colormaps['tab10']
    out = {}
    i = 0
    for v in variants:
        if v == 'baseline':
            out[v] = 'black'
        else:
            out[v] = cmap(i % 10)
            i += 1
    return out


def learning_curve(runs: Sequence[Run], grid: np.ndarray, window: int) -> np.ndarray:
    """
    :return: ``(seeds, len(grid))``: each run's running mean (over ``window`` training
        episodes) of training returns, interpolated at ``grid`` (total env steps); NaN before
        a run's first training episode and past its budget.
    """
    curves = np.full((len(runs), len(grid)), np.nan)
    for i, run in enumerate(runs):
        if len(run.train_steps) == 0:
            continue
        smooth = running_mean(run.train_returns, window)
        y = np.interp(grid, run.train_steps, smooth, left=np.nan, right=smooth[-1])
        y[grid > max(run.total_steps, run.train_steps[-1])] = np.nan
        curves[i] = y
    return curves


def _safe(name: str) -> str:
    return ''.join(c if c.isalnum() or c in '-_.' else '_' for c in name)


def cmd_report(args) -> int:
    """
    The ``report`` command: read every finished run under DIR and write to REPORT_DIR

    - ``episodes_tidy.csv``: env, algo, variant, seed, env_step, phase, return (all episodes);
    - ``runs.csv``: one row per run (mean lifetime return, reverts, steps, eval steps, wall);
    - ``curves_<env>_<algo>.png``: training-episode returns against total env steps
      (evaluation steps included), the running mean over ``--window`` episodes of each seed
      interpolated on a common grid, mean over seeds with a band of +-0.5 std;
    - ``lifetime_return.png``: mean lifetime return (mean over a run's training episodes,
      never evaluation episodes) per env and variant with 95% bootstrap CIs over seeds;
    - ``probability_of_improvement.png``: P(variant > baseline) per env and aggregated over
      envs, with 95% stratified-bootstrap CIs;
    - ``threshold_sensitivity.png`` when variants differ only in threshold;
    - ``results.md``: the tables and figures.
    """
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    src = Path(args.dir)
    dst = Path(args.out) if args.out else src / 'report'
    runs, unfinished = load_runs(src)
    if not runs:
        print(f'report: no finished run under {src}', file=sys.stderr)
        return 1
    dst.mkdir(parents=True, exist_ok=True)
    reps, seed, window = args.reps, args.bootstrap_seed, args.window

    # --- tables -------------------------------------------------------------------------
    with open(dst / 'episodes_tidy.csv', 'w', newline='') as f:
        w = csv.writer(f)
        w.writerow(('env', 'algo', 'variant', 'seed', 'env_step', 'phase', 'return'))
        for r in runs:
            ep = r.episodes
            for s, ph, ret in zip(ep.env_step.tolist(), ep.phase.tolist(), ep.ret.tolist()):
                w.writerow((r.env, r.algo, r.variant, r.seed, s, ph, repr(ret)))
    with open(dst / 'runs.csv', 'w', newline='') as f:
        w = csv.writer(f)
        w.writerow(('env', 'algo', 'variant', 'seed', 'threshold', 'mean_lifetime_return',
                    'train_episodes', 'reverts', 'revert_requests', 'total_steps',
                    'eval_steps', 'wall_s', 'lr'))
        for r in sorted(runs, key=lambda r: (r.env, r.algo, r.variant, r.seed)):
            w.writerow((r.env, r.algo, r.variant, r.seed,
                        '' if r.threshold is None else r.threshold, repr(r.lifetime),
                        len(r.train_returns), r.reverts, r.done.get('revert_requests', ''),
                        r.total_steps, r.eval_steps, r.wall_s, '' if r.lr is None else r.lr))

    envs = sorted({r.env for r in runs})
    algos = sorted({r.algo for r in runs})
    variants = variant_order(r.variant for r in runs)
    colors = _colors(variants)
    by_key: Dict[Tuple[str, str, str], List[Run]] = {}
    for r in runs:
        by_key.setdefault(r.key, []).append(r)
    for lst in by_key.values():
        lst.sort(key=lambda r: r.seed)

    def scores(env, algo, variant) -> np.ndarray:
        return np.array([r.lifetime for r in by_key.get((env, algo, variant), [])])

    figures = []

    # --- (a) learning curves ------------------------------------------------------------
    for env in envs:
        for algo in algos:
            present = [v for v in variants if (env, algo, v) in by_key]
            if not present:
                continue
            top = max(r.total_steps for v in present for r in by_key[(env, algo, v)])
            grid = np.linspace(0, top, 250)
            fig, ax = plt.subplots(figsize=(7, 4.2))
            for v in present:
                curves = learning_curve(by_key[(env, algo, v)], grid, window)
                ok = np.isfinite(curves).any(axis=0)
                if not ok.any():
                    continue
                with warnings.catch_warnings():  # columns where only some seeds have data
                    warnings.simplefilter('ignore', RuntimeWarning)
                    mean = np.nanmean(curves[:, ok], axis=0)
                    std = np.nanstd(curves[:, ok], axis=0)
                ax.plot(grid[ok], mean, color=colors[v], lw=1.5,
                        label=f'{v} (n={len(curves)})')
                ax.fill_between(grid[ok], mean - 0.5 * std, mean + 0.5 * std,
                                color=colors[v], alpha=0.2, lw=0)
            ax.set_xlabel('total environment steps (evaluation steps included)')
            ax.set_ylabel(f'training episode return (running mean of {window})')
            ax.set_title(f'{env} — {algo}: mean over seeds ± 0.5 std')
            ax.grid(alpha=0.3)
            ax.legend(fontsize=8)
            fig.tight_layout()
            name = f'curves_{_safe(env)}_{_safe(algo)}.png'
            fig.savefig(dst / name, dpi=120, bbox_inches='tight')
            plt.close(fig)
            figures.append((f'Learning curves: {env}, {algo}', name))

    # --- (b) mean lifetime return with CIs ----------------------------------------------
    lifetime: Dict[Tuple[str, str, str], Tuple[float, float, float]] = {}
    for key, lst in by_key.items():
        lifetime[key] = bootstrap_mean([np.array([r.lifetime for r in lst])], reps,
                                       _rng(seed, 'lifetime', *key))
    fig, axes = plt.subplots(len(algos), len(envs), squeeze=False,
                             figsize=(max(4.5, 3.2 * len(envs)), 3.4 * len(algos)))
    for i, algo in enumerate(algos):
        for j, env in enumerate(envs):
            ax = axes[i][j]
            present = [v for v in variants if (env, algo, v) in lifetime]
            for k, v in enumerate(present):
                point, lo, hi = lifetime[(env, algo, v)]
                ax.bar(k, point, color=colors[v], alpha=0.85)
                ax.errorbar(k, point, yerr=[[point - lo], [hi - point]], color='k', capsize=3)
            ax.set_xticks(range(len(present)))
            ax.set_xticklabels(present, rotation=40, ha='right', fontsize=7)
            ax.set_title(f'{env} — {algo}', fontsize=9)
            ax.grid(axis='y', alpha=0.3)
            if j == 0:
                ax.set_ylabel('mean lifetime return\n(training episodes, 95% CI)')
    fig.tight_layout()
    fig.savefig(dst / 'lifetime_return.png', dpi=120, bbox_inches='tight')
    plt.close(fig)
    figures.append(('Mean lifetime return (95% bootstrap CIs over seeds)', 'lifetime_return.png'))

    # --- (c) probability of improvement over baseline -----------------------------------
    poi: Dict[Tuple[str, str, str], Tuple[float, float, float]] = {}
    poi_aggregate: Dict[Tuple[str, str], Tuple[float, float, float, int]] = {}
    others = [v for v in variants if v != 'baseline']
    for algo in algos:
        for v in others:
            pairs = []
            for env in envs:
                x, y = scores(env, algo, v), scores(env, algo, 'baseline')
                if len(x) and len(y):
                    poi[(env, algo, v)] = bootstrap_poi([(x, y)], reps,
                                                        _rng(seed, 'poi', env, algo, v))
                    pairs.append((x, y))
            if pairs:
                poi_aggregate[(algo, v)] = (*bootstrap_poi(
                    pairs, reps, _rng(seed, 'poi-aggregate', algo, v)), len(pairs))
    if poi:
        rows = []
        for algo in algos:
            for v in others:
                for env in envs:
                    if (env, algo, v) in poi:
                        rows.append((f'{algo} {v} — {env}', poi[(env, algo, v)], colors[v], 'o'))
                if (algo, v) in poi_aggregate and poi_aggregate[(algo, v)][3] > 1:
                    rows.append((f'{algo} {v} — all envs', poi_aggregate[(algo, v)][:3],
                                 colors[v], 'D'))
        fig, ax = plt.subplots(figsize=(7, max(2.4, 0.35 * len(rows) + 1.4)))
        for k, (label, (point, lo, hi), color, marker) in enumerate(rows):
            y = len(rows) - 1 - k
            ax.plot([lo, hi], [y, y], color=color, lw=3, alpha=0.6)
            ax.plot(point, y, marker=marker, color=color)
        ax.axvline(0.5, color='grey', ls='--', lw=1)
        ax.set_yticks(range(len(rows)))
        ax.set_yticklabels([r[0] for r in reversed(rows)], fontsize=7)
        ax.set_xlim(-0.02, 1.02)
        ax.set_xlabel('P(variant > baseline), seeds\' mean lifetime returns (95% CI)')
        fig.tight_layout()
        fig.savefig(dst / 'probability_of_improvement.png', dpi=120, bbox_inches='tight')
        plt.close(fig)
        figures.append(('Probability of improvement over baseline', 'probability_of_improvement.png'))

    # --- threshold sensitivity ----------------------------------------------------------
    families: Dict[str, List[str]] = {}
    for v in others:
        families.setdefault(parse_variant(v).family, []).append(v)
    sweeps = {fam: vs for fam, vs in families.items()
              if len({parse_variant(v).threshold for v in vs}) >= 2}
    if sweeps:
        panels = [(env, algo) for env in envs for algo in algos
                  if any((env, algo, v) in lifetime for vs in sweeps.values() for v in vs)]
        fig, axes = plt.subplots(1, len(panels), squeeze=False,
                                 figsize=(max(5, 4.5 * len(panels)), 3.6))
        for ax, (env, algo) in zip(axes[0], panels):
            for fam, vs in sweeps.items():
                pts = sorted((parse_variant(v).threshold, lifetime[(env, algo, v)])
                             for v in vs if (env, algo, v) in lifetime)
                t = np.array([p[0] for p in pts])
                m = np.array([p[1][0] for p in pts])
                lo = np.array([p[1][1] for p in pts])
                hi = np.array([p[1][2] for p in pts])
                ax.errorbar(t, m, yerr=[m - lo, hi - m], marker='o', capsize=3, label=fam)
            if (env, algo, 'baseline') in lifetime:
                point, lo, hi = lifetime[(env, algo, 'baseline')]
                ax.axhline(point, color='k', ls='--', lw=1, label='baseline')
                ax.axhspan(lo, hi, color='k', alpha=0.08)
            ax.set_xlabel('threshold')
            ax.set_ylabel('mean lifetime return (95% CI)')
            ax.set_title(f'{env} — {algo}', fontsize=9)
            ax.grid(alpha=0.3)
            ax.legend(fontsize=7)
        fig.tight_layout()
        fig.savefig(dst / 'threshold_sensitivity.png', dpi=120, bbox_inches='tight')
        plt.close(fig)
        figures.append(('Threshold sensitivity', 'threshold_sensitivity.png'))

    # --- (d) results.md -------------------------------------------------------------------
    lines = ['# ctrlz experiment report', '',
             f'Runs: {len(runs)} finished under `{src}`'
             + (f'; {len(unfinished)} unfinished, left out: ' + ', '.join(
                 f'`{u}`' for u in unfinished) if unfinished else '') + '.', '',
             'Definitions:', '',
             '- **mean lifetime return**: the mean return over all of a run\'s *training* '
             'episodes (with exploration noise; evaluation episodes, of frozen and often '
             'reverted-to policies, are left out, as in the paper); mean over seeds with a 95% percentile-bootstrap CI '
             f'over seeds ({reps} resamples, seeded).',
             '- **P(improvement)**: rliable\'s probability of improvement of the variant over '
             'the baseline, P(X > Y) + 0.5 P(X = Y) with X, Y the seeds\' mean lifetime '
             'returns; 95% CI from the stratified independent bootstrap (both sides resampled '
             'within each env); the aggregate averages it over envs.',
             '- **reverts / run**: reverts the trainer applied (episodes.csv `reverted`), mean '
             'over seeds.',
             '- **extra eval steps / run**: env steps spent in evaluation episodes (the baseline '
             'spends none). The budget (total_steps) includes them, so they are steps taken away '
             'from training; the share of the budget is in parentheses. Rolling evaluation uses '
             'the training episodes themselves: 0 extra steps.',
             '- **gain**: mean lifetime return of the variant minus the baseline\'s (95% '
             'bootstrap CI); **gain / extra 1k steps**: gain divided by the extra eval steps in '
             'thousands; not defined for 0 extra steps (rolling), so gain and extra steps are '
             'reported separately.', '',
             '## Results', '',
             '| env | algo | variant | n seeds | mean lifetime return [95% CI] | P(improvement '
             'over baseline) [95% CI] | reverts / run | extra eval steps / run (share) | gain '
             'over baseline [95% CI] | gain / extra 1k steps |',
             '|---|---|---|---:|---|---|---:|---:|---|---:|']
    for env in envs:
        for algo in algos:
            base = by_key.get((env, algo, 'baseline'), [])
            base_eval = float(np.mean([r.eval_steps for r in base])) if base else 0.0
            for v in variants:
                lst = by_key.get((env, algo, v))
                if not lst:
                    continue
                point, lo, hi = lifetime[(env, algo, v)]
                p = poi.get((env, algo, v))
                poi_text = '—' if p is None else f'{p[0]:.2f} [{p[1]:.2f}, {p[2]:.2f}]'
                reverts = np.mean([r.reverts for r in lst])
                extra = float(np.mean([r.eval_steps for r in lst])) - base_eval
                share = extra / np.mean([r.total_steps for r in lst])
                if v == 'baseline' or not base:
                    gain_text, per_k = '—', '—'
                else:
                    g = bootstrap_difference(scores(env, algo, v), scores(env, algo, 'baseline'),
                                             reps, _rng(seed, 'gain', env, algo, v))
                    gain_text = f'{g[0]:+.2f} [{g[1]:+.2f}, {g[2]:+.2f}]'
                    per_k = (f'{g[0] / (extra / 1000):+.3f}' if extra > 0
                             else 'n/a (0 extra steps)')
                lines.append(f'| {env} | {algo} | {v} | {len(lst)} | {point:.2f} [{lo:.2f}, '
                             f'{hi:.2f}] | {poi_text} | {reverts:.2f} | {extra:.0f} '
                             f'({100 * share:.1f}%) | {gain_text} | {per_k} |')
    if poi_aggregate:
        lines += ['', '## Probability of improvement over baseline, aggregated over envs', '',
                  '| algo | variant | n envs | P(improvement) [95% CI] |', '|---|---|---:|---|']
        for (algo, v), (p, lo, hi, n) in sorted(poi_aggregate.items(),
                                                key=lambda kv: (kv[0][0], variants.index(kv[0][1]))):
            lines.append(f'| {algo} | {v} | {n} | {p:.2f} [{lo:.2f}, {hi:.2f}] |')
    if sweeps:
        lines += ['', '## Threshold sensitivity', '',
                  '| env | algo | variant family | threshold | n seeds | mean lifetime return '
                  '[95% CI] |', '|---|---|---|---:|---:|---|']
        for env in envs:
            for algo in algos:
                for fam, vs in sweeps.items():
                    for v in sorted(vs, key=lambda v: parse_variant(v).threshold):
                        if (env, algo, v) in lifetime:
                            point, lo, hi = lifetime[(env, algo, v)]
                            lines.append(f'| {env} | {algo} | {fam} | {parse_variant(v).threshold:g}'
                                         f' | {len(by_key[(env, algo, v)])} | {point:.2f} '
                                         f'[{lo:.2f}, {hi:.2f}] |')
    lines += ['', '## Figures', '']
    for title, name in figures:
        lines += [f'### {title}', '', f'![{title}]({name})', '']
    lines += ['Tables: `runs.csv` (one row per run), `episodes_tidy.csv` (every episode).', '']
    (dst / 'results.md').write_text('\n'.join(lines))
    print(f'report: {len(runs)} runs -> {dst}/results.md'
          + (f' ({len(unfinished)} unfinished left out)' if unfinished else ''))
    return 0


# =========================================================================================
# command line
# =========================================================================================

def main(argv=None) -> int:
    parser = argparse.ArgumentParser(
        prog='runner.py', description='Run a grid of ctrlz experiments, and report on them.',
        epilog=__doc__.split('\n\n', 1)[1], formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest='command', required=True)
    run = sub.add_parser('run', help='run (or resume) every run of a grid')
    run.add_argument('grid', help='grid file (JSON), e.g. experiments/grids/high_lr.json')
    run.add_argument('--out', required=True, help='directory of the runs')
    run.add_argument('--jobs', type=int, default=None,
                     help='runs at a time (default: os.cpu_count())')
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
    args = parser.parse_args(argv)
    if args.command == 'run':
        return cmd_run(args)
    return cmd_report(args)


if __name__ == '__main__':
    sys.exit(main())
