"""The report's statistics: rliable's definitions (Agarwal et al. 2021) in numpy, seeded.

rliable itself is not used: rliable 1.2.0 resolves with pip next to this environment's pins, but
its ``arch`` 7.2.0 does not import with the pandas 3 it brings, and it would add pandas,
statsmodels, arch and seaborn. Checked against rliable (with pandas 2.3) on random data:
identical point estimates, CIs within Monte Carlo error.
"""

import json
from typing import Sequence, Tuple
import zlib

import numpy as np


def rng_for(seed: int, *key) -> np.random.Generator:
    """A generator for one quantity: the same CI whatever else the report computes."""
    return np.random.default_rng([seed, zlib.crc32(json.dumps(key, default=str).encode())])


def probability_of_improvement(x: np.ndarray, y: np.ndarray) -> float:
    """P(X > Y) + 0.5 P(X = Y) over all pairs of a run of X and a run of Y (rliable)."""
    x, y = np.asarray(x, float), np.asarray(y, float)
    gt = (x[:, None] > y[None, :]).mean()
    eq = (x[:, None] == y[None, :]).mean()
    return float(gt + 0.5 * eq)


def percentile_ci(samples: np.ndarray, alpha: float = 0.05) -> Tuple[float, float]:
    """:return: The ``1 - alpha`` percentile interval of bootstrap ``samples``."""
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
    lo, hi = percentile_ci(reps_means / len(scores), alpha)
    return point, lo, hi


def bootstrap_difference(x: np.ndarray, y: np.ndarray, reps: int, rng: np.random.Generator,
                         alpha: float = 0.05) -> Tuple[float, float, float]:
    """:return: ``mean(x) - mean(y)`` with a bootstrap CI (independent resampling of each)."""
    x, y = np.asarray(x, float), np.asarray(y, float)
    bx = x[rng.integers(0, len(x), size=(reps, len(x)))].mean(axis=1)
    by = y[rng.integers(0, len(y), size=(reps, len(y)))].mean(axis=1)
    lo, hi = percentile_ci(bx - by, alpha)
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
        chunk = max(1, int(2e7 // max(1, len(x) * len(y))))  # bounds the (n, x, y) arrays
        for start in range(0, reps, chunk):
            n = min(chunk, reps - start)
            xs = x[rng.integers(0, len(x), size=(n, len(x)))][:, :, None]
            ys = y[rng.integers(0, len(y), size=(n, len(y)))][:, None, :]
            total[start:start + n] += ((xs > ys).mean(axis=(1, 2))
                                       + 0.5 * (xs == ys).mean(axis=(1, 2)))
    lo, hi = percentile_ci(total / len(pairs), alpha)
    return point, lo, hi
