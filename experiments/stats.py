"""The report's statistics: rliable's definitions (Agarwal et al. 2021) in numpy, seeded.

rliable itself is not used: rliable 1.2.0 resolves with pip next to this environment's pins, but
its ``arch`` 7.2.0 does not import with the pandas 3 it brings, and it would add pandas,
statsmodels, arch and seaborn. Checked against rliable (with pandas 2.3) on random data:
identical point estimates, CIs within Monte Carlo error.
"""

from dataclasses import dataclass
import json
import math
from typing import List, Sequence, Tuple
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


#: Below this many seeds no cell is called significant on a bootstrap CI: the percentile
#: bootstrap under-covers at small n (at n = 5 it is about as wide as a +-1.3 sd interval).
MIN_SEEDS_FOR_BOOTSTRAP = 10
#: Exact sign-flip tests enumerate all 2^n sign assignments up to this n, then sample.
EXACT_SIGN_FLIP_MAX_N = 20


def sign_flip_test(differences: Sequence[float], rng: np.random.Generator = None,
                   samples: int = 200_000) -> float:
    """
    The paired permutation test on the mean of per-seed differences: under the null hypothesis
    (no effect) each seed's difference is as likely to have either sign, so the p-value is the
    share of the 2^n sign assignments whose |mean| is at least the observed |mean| (two-sided).
    Exact (all 2^n assignments) up to :data:`EXACT_SIGN_FLIP_MAX_N` seeds, else a seeded Monte
    Carlo estimate with the observed assignment counted. Valid at any n; its smallest p-value
    is 2 / 2^n (0.0625 at n = 5: five seeds can never give p < 0.05).

    :return: The two-sided p-value (1.0 without any non-zero difference).
    """
    d = np.asarray(differences, float)
    d = d[d != 0.0]  # a zero difference has no sign: it adds nothing to any assignment
    n = d.size
    if n == 0:
        return 1.0
    observed = abs(d.sum())
    # Compare sums with a relative tolerance: the observed assignment must count as "at least
    # as extreme" whatever the rounding of a sum taken in another order.
    tol = 1e-9 * max(1.0, float(np.abs(d).sum()))
    if n <= EXACT_SIGN_FLIP_MAX_N:
        signs = 1 - 2 * ((np.arange(2 ** n)[:, None] >> np.arange(n)[None, :]) & 1)
        sums = np.abs(signs @ d)
        return float((sums >= observed - tol).mean())
    rng = rng if rng is not None else np.random.default_rng(0)
    signs = rng.choice((-1.0, 1.0), size=(samples, n))
    hits = int((np.abs(signs @ d) >= observed - tol).sum())
    return float((hits + 1) / (samples + 1))


def sign_test(differences: Sequence[float]) -> Tuple[int, int, float]:
    """
    The exact two-sided sign test on paired differences: under the null hypothesis (no effect)
    each non-zero difference is as likely positive as negative, so the count of positive ones
    is Binomial(n, 1/2). It uses only the signs, so differences of different units (cells of
    different environments) can be pooled; each pair must be independent of the others.

    :return: ``(above, below, p)``: the positive and negative differences (a zero one has no
        sign and is left out) and the two-sided p-value (1.0 without a non-zero difference).
    """
    d = np.asarray(differences, float)
    above, below = int((d > 0).sum()), int((d < 0).sum())
    n = above + below
    if n == 0:
        return above, below, 1.0
    tail = sum(math.comb(n, i) for i in range(min(above, below) + 1))
    return above, below, min(1.0, 2 * tail / 2 ** n)


def wilcoxon_signed_rank(differences: Sequence[float]) -> float:
    """:return: The two-sided p-value of the Wilcoxon signed-rank test on the per-seed
    differences (scipy; exact where scipy can be, zero differences dropped), NaN when every
    difference is zero."""
    from scipy.stats import wilcoxon
    d = np.asarray(differences, float)
    d = d[d != 0.0]
    if d.size == 0:
        return float('nan')
    return float(wilcoxon(d, zero_method='wilcox', alternative='two-sided').pvalue)


def holm(pvalues: Sequence[float]) -> List[float]:
    """:return: Holm's step-down adjusted p-values, in the order given (family-wise error
    rate controlled over the family; NaN stays NaN and is left out of the family)."""
    p = np.asarray(pvalues, float)
    out = np.full(p.shape, np.nan)
    valid = np.flatnonzero(~np.isnan(p))
    m = valid.size
    order = valid[np.argsort(p[valid], kind='stable')]
    running = 0.0
    for rank, i in enumerate(order):
        running = max(running, min(1.0, (m - rank) * p[i]))
        out[i] = running
    return out.tolist()


def verdict(difference: float, p: float, alpha: float = 0.05) -> str:
    """:return: ``higher`` or ``lower`` where the paired test's p-value is below ``alpha`` (by
    the sign of the mean difference), else ``level``. A bootstrap CI alone never decides."""
    if np.isnan(p) or p >= alpha or difference == 0:
        return 'level'
    return 'higher' if difference > 0 else 'lower'


@dataclass(frozen=True)
class PairedComparison:
    """Per-seed differences (one cell minus the other, same seed) and what they say."""

    n: int            #: seeds in both cells
    mean: float       #: mean difference
    low: float        #: 95% percentile-bootstrap CI over seeds (pairs resampled together)
    high: float
    p_sign_flip: float  #: :func:`sign_flip_test`, two-sided: the test that decides
    p_wilcoxon: float   #: :func:`wilcoxon_signed_rank`, two-sided, beside it

    @property
    def verdict(self) -> str:
        """``higher``/``lower`` by the sign-flip test at 0.05, else ``level``."""
        return verdict(self.mean, self.p_sign_flip)


def paired_comparison(differences: Sequence[float], reps: int,
                      rng: np.random.Generator) -> PairedComparison:
    """:return: The :class:`PairedComparison` of per-seed ``differences``."""
    d = np.asarray(differences, float)
    means = d[rng.integers(0, len(d), size=(reps, len(d)))].mean(axis=1)
    lo, hi = percentile_ci(means)
    return PairedComparison(int(d.size), float(d.mean()), lo, hi, sign_flip_test(d, rng),
                            wilcoxon_signed_rank(d))


def format_p(p: float) -> str:
    """:return: A p-value for a table: three decimals, ``<0.001`` below, ``—`` for NaN."""
    if np.isnan(p):
        return '—'
    return '<0.001' if p < 0.001 else f'{p:.3f}'
