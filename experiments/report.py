"""The report on a directory of finished runs: what each run scored, the statistics over seeds,
and the files (:func:`write_report`).

It writes to REPORT_DIR

- ``episodes_tidy.csv``: env, algo, variant, seed, env_step, phase, return (all episodes);
- ``runs.csv``: one row per run (mean lifetime return, reverts, steps, eval steps, wall);
- ``curves_<env>_<algo>.png``: training-episode returns against total env steps
  (evaluation steps included), the running mean over ``window`` episodes of each seed
  interpolated on a common grid, mean over seeds with a band of +-0.5 std;
- ``lifetime_return.png``: mean lifetime return (mean over every episode of a run, training
  and evaluation, as the paper counts it) per env and variant with 95% bootstrap CIs over seeds;
- ``probability_of_improvement.png``: P(variant > baseline) per env and aggregated over
  envs, with 95% stratified-bootstrap CIs;
- ``threshold_sensitivity.png`` when variants differ only in threshold;
- ``results.md``: the tables and figures.

The figures are in :mod:`experiments.figures`, the tables in :mod:`experiments.tables`, the
statistics in :mod:`experiments.stats`, what the reverts did in :mod:`experiments.revert_effect`,
labelled cells against their unlabelled ones seed by seed in :mod:`experiments.paired`.
"""

import json
import math
from pathlib import Path
import sys
from typing import Dict, List, Optional, Tuple

import numpy as np

from experiments import figures, tables
from experiments.collapses import Collapse, collapses, final_return
from experiments.episodes import read_episodes, summarize
from experiments.runs import read_done
from experiments.stats import (bootstrap_mean, bootstrap_poi, paired_comparison,
                               PairedComparison, rng_for)
from experiments.variants import parse_variant, variant_order

Key = Tuple[str, str, str]  # (env, algo, variant)
CI = Tuple[float, float, float]  # (point, low, high)
#: The per-run scores the report compares: the mean lifetime return over every episode lived
#: (the paper's metric, the headline) and the step-weighted one (per env step), the same two
#: over the training episodes only, the mean over the episodes after the random warm-up, and
#: the final return (training episodes of the last 30k steps).
METRICS = ('lifetime', 'step_weighted', 'train_lifetime', 'train_step_weighted',
           'after_warmup', 'final')


class Run:
    """A finished run as the report sees it."""

    def __init__(self, run_dir: Path, done: Dict, until_step: Optional[int] = None):
        spec = done['spec']
        self.dir = run_dir
        self.env, self.algo, self.variant = spec['env'], spec['algo'], spec['variant']
        self.seed = int(spec['seed'])
        self.threshold = spec.get('threshold')
        self.done = done
        self.episodes = ep = read_episodes(run_dir / 'episodes.csv')
        if until_step is not None:
            self.episodes = ep = ep.until(until_step)
        config = _config_in_force(run_dir)
        summary = summarize(ep, max(0, int(config.get('start_steps') or 0)))
        self.train_steps = ep.env_step[ep.train]
        self.train_returns = ep.return_[ep.train]
        self.lifetime = summary.lifetime
        self.step_weighted = summary.step_weighted
        self.train_lifetime = summary.train_lifetime
        self.train_step_weighted = summary.train_step_weighted
        self.after_warmup = summary.after_warmup
        self.final = final_return(ep)
        self.eval_steps = summary.eval_steps
        self.reverts = len(summary.reverts)
        self.lr = config.get('lr', spec['trainer'].get('lr'))
        self.total_steps = int(config.get('total_steps') or spec['trainer'].get('total_steps')
                               or summary.env_steps)
        if until_step is not None:
            self.total_steps = min(self.total_steps, until_step)
        self.wall_s = float(done.get('wall_s', math.nan))

    @property
    def key(self) -> Key:
        return self.env, self.algo, self.variant


def _config_in_force(run_dir: Path) -> Dict:
    """:return: The trainer's resolved config from its config.json ({} if unreadable)."""
    try:
        config = json.loads((run_dir / 'config.json').read_text())
    except (OSError, ValueError):
        return {}
    if isinstance(config.get('config'), dict):  # {"config": resolved, "base_config": ...}
        config = config['config']
    return config


def load_runs(out: Path, until_step: Optional[int] = None) -> Tuple[List[Run], List[str]]:
    """:return: The finished runs under ``out`` and the directories of unfinished ones; with
    ``until_step``, each run cut at that env step (:meth:`Episodes.until`)."""
    runs, unfinished = [], []
    for seed_dir in sorted(p for p in Path(out).rglob('seed*') if p.is_dir()):
        if not (seed_dir / 'run.json').exists() and not (seed_dir / 'done.json').exists():
            continue
        done = read_done(seed_dir)
        if done is None:
            unfinished.append(str(seed_dir.relative_to(out)))
            continue
        run = Run(seed_dir, done, until_step)
        if math.isnan(run.lifetime):
            unfinished.append(str(seed_dir.relative_to(out)) + ' (no training episodes)')
            continue
        runs.append(run)
    return runs, unfinished


def group(runs: List[Run]) -> Dict[Key, List[Run]]:
    """:return: The runs by (env, algo, variant), each list in seed order."""
    by_key: Dict[Key, List[Run]] = {}
    for r in sorted(runs, key=lambda r: r.seed):
        by_key.setdefault(r.key, []).append(r)
    return by_key


def seed_differences(by_key: Dict[Key, List[Run]], env: str, algo: str, variant: str,
                     metric: str = 'lifetime', against: str = 'baseline') -> List[float]:
    """:return: ``variant`` minus ``against`` in ``metric``, seed by seed, over the seeds
    both have (NaN left out)."""
    theirs = {r.seed: getattr(r, metric) for r in by_key.get((env, algo, against), [])}
    diffs = [getattr(r, metric) - theirs[r.seed]
             for r in by_key.get((env, algo, variant), []) if r.seed in theirs]
    return [d for d in diffs if not math.isnan(d)]


class Results:
    """The runs grouped by (env, algo, variant), and the statistics over their seeds."""

    def __init__(self, runs: List[Run], reps: int, seed: int):
        self.runs, self.reps, self.seed = runs, reps, seed
        self._paired: Dict[Tuple, Optional[PairedComparison]] = {}
        self._collapses: Dict[Tuple, List[Collapse]] = {}
        self.envs = sorted({r.env for r in runs})
        self.algos = sorted({r.algo for r in runs})
        self.variants = variant_order(r.variant for r in runs)
        self.others = [v for v in self.variants if v != 'baseline']
        self.by_key = group(runs)
        #: per metric (:data:`METRICS`): its mean over seeds with a CI, and P(improvement)
        #: per (env, algo, variant) and per (algo, variant) over envs
        self.mean: Dict[str, Dict[Key, CI]] = {}
        self.poi_by: Dict[str, Dict[Key, CI]] = {}
        self.poi_aggregate_by: Dict[str, Dict] = {}
        for metric in METRICS:
            tag = 'lifetime' if metric == 'lifetime' else f'lifetime-{metric}'
            self.mean[metric] = {
                key: bootstrap_mean([np.array([getattr(r, metric) for r in lst])], reps,
                                    rng_for(seed, tag, *key))
                for key, lst in self.by_key.items()}
            self.poi_by[metric], self.poi_aggregate_by[metric] = \
                self._probability_of_improvement(metric)
        self.lifetime = self.mean['lifetime']
        self.poi, self.poi_aggregate = self.poi_by['lifetime'], self.poi_aggregate_by['lifetime']
        self.sweeps = self._threshold_sweeps()

    def scores(self, env: str, algo: str, variant: str, metric: str = 'lifetime') -> np.ndarray:
        """:return: The seeds' values of ``metric`` (default: mean lifetime return)."""
        return np.array([getattr(r, metric) for r in self.by_key.get((env, algo, variant), [])])

    def paired(self, env: str, algo: str, variant: str, metric: str = 'lifetime',
               against: str = 'baseline') -> Optional[PairedComparison]:
        """:return: ``variant`` against ``against`` seed by seed in ``metric`` over the seeds
        both have (None when they share none)."""
        key = (env, algo, variant, metric, against)
        if key not in self._paired:  # the tables ask for the same comparison more than once
            self._paired[key] = self._pair(*key)
        return self._paired[key]

    def collapses(self, run: Run, floor: float) -> List[Collapse]:
        """:return: ``run``'s collapses above ``floor`` (:func:`experiments.collapses.collapses`),
        computed once: both collapse tables ask for every run's."""
        key = (*run.key, run.seed, floor)
        if key not in self._collapses:
            self._collapses[key] = collapses(run.episodes, floor)
        return self._collapses[key]

    def _differences(self, env, algo, variant, metric, against='baseline') -> List[float]:
        return seed_differences(self.by_key, env, algo, variant, metric, against)

    def _pair(self, env, algo, variant, metric, against) -> Optional[PairedComparison]:
        diffs = self._differences(env, algo, variant, metric, against)
        if not diffs:
            return None
        return paired_comparison(diffs, self.reps, rng_for(self.seed, 'paired', metric, env,
                                                           algo, variant, against))

    def pooled(self, variant: str, metric: str = 'lifetime') -> List[float]:
        """:return: ``variant``'s per-seed differences from the baseline in ``metric``, over
        every (env, algo) cell where both ran (for a test on signs: units differ by cell)."""
        return [d for env in self.envs for algo in self.algos
                for d in self._differences(env, algo, variant, metric)]

    def _probability_of_improvement(self, metric: str):
        """:return: P(variant > baseline) in ``metric`` per (env, algo, variant), and per
        (algo, variant) over envs with the number of envs."""
        tag = '' if metric == 'lifetime' else f'-{metric}'
        poi: Dict[Key, CI] = {}
        aggregate: Dict[Tuple[str, str], Tuple[float, float, float, int]] = {}
        for algo in self.algos:
            for v in self.others:
                pairs = []
                for env in self.envs:
                    x = self.scores(env, algo, v, metric)
                    y = self.scores(env, algo, 'baseline', metric)
                    if len(x) and len(y):
                        poi[(env, algo, v)] = bootstrap_poi(
                            [(x, y)], self.reps, rng_for(self.seed, 'poi' + tag, env, algo, v))
                        pairs.append((x, y))
                if pairs:
                    aggregate[(algo, v)] = (*bootstrap_poi(
                        pairs, self.reps,
                        rng_for(self.seed, 'poi-aggregate' + tag, algo, v)), len(pairs))
        return poi, aggregate

    def _threshold_sweeps(self) -> Dict[str, List[str]]:
        """:return: Variant families with two or more thresholds, and their variants."""
        families: Dict[str, List[str]] = {}
        for v in self.others:
            families.setdefault(parse_variant(v).family, []).append(v)
        return {fam: vs for fam, vs in families.items()
                if len({parse_variant(v).threshold for v in vs}) >= 2}


def write_report(src: Path, dst: Path, window: int, reps: int, seed: int,
                 until_step: Optional[int] = None, holm_family: bool = False) -> int:
    """Write the report on the finished runs under ``src`` to ``dst``; with ``until_step``,
    on the runs cut at that env step, as a shorter budget would have run them; with
    ``holm_family``, with Holm's correction over every supervised cell (one family). :return:
    0, or 1 if there is no finished run."""
    src = Path(src)
    runs, unfinished = load_runs(src, until_step)
    if not runs:
        print(f'report: no finished run under {src}', file=sys.stderr)
        return 1
    dst = Path(dst)
    dst.mkdir(parents=True, exist_ok=True)
    tables.write_episodes_tidy(runs, dst / 'episodes_tidy.csv')
    tables.write_runs_csv(runs, dst / 'runs.csv')
    res = Results(runs, reps, seed)
    made = figures.learning_curves(res, dst, window)
    made += [f for f in (figures.lifetime_return(res, dst),
                         figures.probability_of_improvement(res, dst),
                         figures.threshold_sensitivity(res, dst)) if f is not None]
    tables.write_results_md(res, made, src, unfinished, dst / 'results.md', until_step,
                            holm_family)
    print(f'report: {len(runs)} runs -> {dst}/results.md'
          + (f' ({len(unfinished)} unfinished left out)' if unfinished else ''))
    return 0
