"""
The continual-improvement test of Ctrl-Z: rho of one evaluation against earlier ones.

rho estimates ``P(R_curr > R_prev)``, the probability that the current policy's evaluation
returns are stochastically greater than those of an earlier checkpoint. Ctrl-Z rejects the
hypothesis of continual improvement when ``min(rho) < threshold`` over every earlier checkpoint.

The functions compare one current evaluation against ``K`` earlier evaluations at once, from
summaries that :class:`ctrlz_ros.core.history.History` keeps up to date as checkpoints arrive: the
sorted returns of each evaluation, concatenated (:func:`rho_mann_whitney_rows`), and the
:func:`moments` of each evaluation for the Gaussian and mean tests
(:func:`rho_gaussian_from_moments`, :func:`rho_mean_from_means`). The straightforward
definitions they are tested against (NaN-padded matrices, scipy) live in the tests.

How Mann-Whitney counts ties is a choice (:data:`TIES`: one half, ours, or zero, the paper's
eq. 1); the Gaussian and mean tests have no such choice and ignore it (the mean test's equal
means give 0.5 either way, as its definition says).

Pure numpy and the standard library: no rclpy, no torch, no scipy.
"""

import math
from typing import Tuple

import numpy as np

from ctrlz_msgs_py.records import MAX_ABS_RETURN

__all__ = [
    'TESTS',
    'TIES',
    'check_test',
    'check_ties',
    'ReturnsError',
    'validate_returns',
    'moments',
    'rho_mann_whitney_rows',
    'rho_gaussian_from_moments',
    'rho_mean_from_means',
    'normal_cdf',
]

#: Names of the available tests.
TESTS = ('mann_whitney', 'gaussian', 'mean')
#: How Mann-Whitney rho counts a tie ``C = P``: ``half`` (ours, the U statistic's) or ``zero``
#: (the paper's eq. 1, ``P(C > P)`` alone).
TIES = ('half', 'zero')

_SQRT2 = math.sqrt(2.0)


class ReturnsError(ValueError):
    """Evaluation returns that cannot be tested (empty, not 1-D, NaN, inf, too few)."""


def validate_returns(returns, *, name: str = 'returns', min_size: int = 1) -> np.ndarray:
    """
    Check evaluation returns and return them as a new float64 array.

    :param returns: The episode returns of one evaluation, any 1-D sequence of real numbers.
    :param name: What to call the returns in error messages.
    :param min_size: The fewest returns accepted.
    :return: A 1-D, finite float64 copy of ``returns``.
    :raises ReturnsError: If ``returns`` is not numeric, not 1-D, empty, shorter than
        ``min_size``, or holds NaN or inf (the message names the first offending index).
    """
    try:
        array = np.asarray(returns)
    except (TypeError, ValueError) as exc:
        raise ReturnsError(f'{name} must be a sequence of real numbers: {exc}') from None
    # Reject strings, objects and complex numbers rather than let numpy coerce them.
    if array.dtype.kind not in 'biuf':
        raise ReturnsError(
            f'{name} must be a sequence of real numbers, got dtype {array.dtype}')
    if array.ndim != 1:
        raise ReturnsError(f'{name} must be 1-D, got shape {array.shape}')
    if array.size == 0:
        raise ReturnsError(f'{name} is empty')
    array = array.astype(np.float64, copy=True)
    finite = np.isfinite(array)
    if not finite.all():
        index = int(np.flatnonzero(~finite)[0])
        value = array[index]
        what = 'NaN' if np.isnan(value) else ('inf' if value > 0 else '-inf')
        raise ReturnsError(f'{name} holds {what} at index {index}')
    # Bounded so that no sum or square of the returns can overflow (see MAX_ABS_RETURN).
    large = np.abs(array) > MAX_ABS_RETURN
    if large.any():
        index = int(np.flatnonzero(large)[0])
        raise ReturnsError(f'{name} holds {array[index]:.3g} at index {index}, beyond the '
                           f'bound {MAX_ABS_RETURN:g}')
    if array.size < min_size:
        raise ReturnsError(
            f'{name} has {array.size} value(s), at least {min_size} needed')
    return array


def normal_cdf(z: np.ndarray) -> np.ndarray:
    """
    Standard normal CDF, ``Phi(z) = erfc(-z / sqrt 2) / 2``.

    ``math.erfc`` over a plain list: accurate to double precision in both tails (rho near 0
    is where the threshold bites) and, for the K values of one decision, far cheaper than
    ``np.vectorize``; no scipy needed.
    """
    scaled = (z * (-1.0 / _SQRT2)).tolist()
    return 0.5 * np.fromiter(map(math.erfc, scaled), dtype=np.float64, count=len(scaled))


def moments(returns) -> Tuple[float, float]:
    """
    Return the mean and sample variance (ddof=1) of one evaluation.

    Both are sums of the returns less their minimum, taken with :func:`math.fsum` (correctly
    rounded), so they depend on the returns as a multiset only: the same returns in any order
    give bit-identical moments, and constant returns give their value and a variance of exactly
    0. :class:`~.history.History` and :func:`~.decision.decide` both use this, so identical
    evaluations compare as exactly equal.

    :param returns: The returns of one evaluation, 1-D.
    :return: ``(mean, variance)``; the variance is NaN for a single return.
    :raises ReturnsError: If the returns are invalid.
    """
    return moments_of_valid(validate_returns(returns))


def moments_of_valid(values: np.ndarray) -> Tuple[float, float]:
    """:func:`moments` of returns that :func:`validate_returns` gave (not checked again)."""
    size = values.size
    low = float(values.min())
    deviation = values - low
    offset = math.fsum(deviation.tolist()) / size
    mean = low + offset
    if size < 2:
        return mean, math.nan
    variance = math.fsum(np.square(deviation - offset).tolist()) / (size - 1)
    return mean, variance


def rho_mann_whitney_rows(current, values, counts, ties: str = 'half') -> np.ndarray:
    """
    Compute the Mann-Whitney rho of the current evaluation against each earlier one.

    ``rho = P(C > P) + 0.5 P(C = P) = U / (n m)``, with ``U`` the Mann-Whitney U statistic of the
    current returns ``C`` (``n`` of them) against an earlier evaluation ``P`` (``m`` returns).

    Deviation from the paper (``ties='half'``, the default): its eq. (1) counts only ``C > P``
    and so gives rho = 0 for two identical evaluations (e.g. a solved InvertedPendulum
    returning 1000 in every episode), which would trigger a pointless revert. Here ties count
    one half, as in the U statistic (and rliable's probability of improvement): identical
    evaluations give rho = 0.5. ``ties='zero'`` is the paper's eq. (1): ``rho = P(C > P)``.

    ``O(N log n)`` for ``N`` earlier returns: each is searched among the sorted current ones
    (twice, for ties), and the per-evaluation sums are one ``reduceat``. Sorted rows search
    faster (the searches are predictable), as :class:`ctrlz_ros.core.history.History` keeps them.

    :param current: The current evaluation's returns, 1-D, finite (validated here).
    :param values: ``(N,)`` float64 earlier returns, evaluation after evaluation, finite
        (trusted: the history validated them).
    :param counts: ``(K,)`` number of returns of each evaluation, each >= 1, summing to ``N``.
    :param ties: One of :data:`TIES`.
    :return: ``(K,)`` float64 rho values in ``[0, 1]``.
    :raises ReturnsError: If the current returns are invalid.
    :raises ValueError: If ``ties`` is unknown.
    """
    check_ties(ties)
    current = validate_returns(current, name='current')
    current.sort()
    return rho_mann_whitney_sorted(current, values, counts, ties)


def rho_mann_whitney_sorted(current: np.ndarray, values, counts,
                            ties: str = 'half') -> np.ndarray:
    """:func:`rho_mann_whitney_rows` of current returns already validated and sorted."""
    counts = np.asarray(counts, dtype=np.int64)
    if counts.size == 0:
        return np.zeros(0)
    n = current.size
    # For an earlier return p: #(c > p) = n - right, #(c == p) = right - left, so its share of
    # 2U is 2n - (left + right); with ties counting zero it is 2 #(c > p) = 2n - 2 right.
    levels = current.searchsorted(values, side='right')
    if ties == 'zero':
        levels *= 2
    else:
        levels += current.searchsorted(values, side='left')
    starts = np.zeros(counts.size, dtype=np.int64)
    np.cumsum(counts[:-1], out=starts[1:])
    twice_u = 2 * n * counts - np.add.reduceat(levels, starts)
    # Integer numerator and denominator: equal rationals give bit-equal rho, so ties in the
    # minimum are exact.
    return twice_u / (2.0 * n * counts)


def rho_gaussian_from_moments(mean: float, variance: float, means, variances) -> np.ndarray:
    """
    Compute the Gaussian rho of the current evaluation against each earlier one.

    Each evaluation is fitted with a normal distribution, and
    ``rho = P(C > P) = 1 - Phi(-mu / sigma)`` with ``mu = mean(c) - mean(p)`` and
    ``sigma^2 = var(c) + var(p)`` (sample variances, ddof=1), as in the paper's Method.
    ``sigma = 0`` (both evaluations constant) is defined as the limit of a comparison of
    means: rho = 1 if ``mu > 0``, 0.5 if ``mu == 0``, 0 if ``mu < 0``.

    :param mean: The current evaluation's mean return.
    :param variance: The current evaluation's sample variance (ddof=1).
    :param means: ``(K,)`` earlier evaluations' mean returns.
    :param variances: ``(K,)`` earlier evaluations' sample variances.
    :return: ``(K,)`` float64 rho values in ``[0, 1]``.
    :raises ReturnsError: If a variance is negative or not finite (e.g. NaN for an
        evaluation of a single return).
    """
    means = np.asarray(means, dtype=np.float64)
    variances = np.asarray(variances, dtype=np.float64)
    if not (math.isfinite(variance) and variance >= 0.0):
        raise ReturnsError(
            f'current variance is {variance!r}: the gaussian test needs at least 2 returns')
    if variances.size and not (np.isfinite(variances) & (variances >= 0.0)).all():
        row = int(np.flatnonzero(~(np.isfinite(variances) & (variances >= 0.0)))[0])
        raise ReturnsError(
            f'variance of row {row} is {variances[row]!r}: the gaussian test needs at least '
            '2 returns per evaluation')
    return _gaussian(mean - means, np.sqrt(variance + variances))


def _gaussian(mu: np.ndarray, sigma: np.ndarray) -> np.ndarray:
    """Return ``Phi(mu / sigma)``, with sigma = 0 giving 1, 0.5 or 0 by the sign of mu."""
    degenerate = sigma == 0.0
    z = np.divide(mu, sigma, out=np.zeros_like(mu), where=~degenerate)
    result = normal_cdf(z)
    if degenerate.any():
        result[degenerate] = 0.5 + 0.5 * np.sign(mu[degenerate])
    return result


def rho_mean_from_means(mean: float, means) -> np.ndarray:
    """
    Compare mean returns: the paper's naive baseline.

    rho = 1 if ``mean(c) > mean(p)``, 0.5 if the means are equal, 0 if ``mean(c)`` is lower.

    Exact comparison: means from :func:`moments` are bit-identical for identical evaluations,
    so no rounding tolerance is needed.

    :param mean: The current evaluation's mean return.
    :param means: ``(K,)`` earlier evaluations' mean returns.
    :return: ``(K,)`` float64 values in ``{0, 0.5, 1}``.
    """
    means = np.asarray(means, dtype=np.float64)
    return 0.5 + 0.5 * np.sign(mean - means)


def check_ties(ties: str) -> str:
    """:return: ``ties`` unchanged. :raises ValueError: If it is not one of :data:`TIES`."""
    if not isinstance(ties, str) or ties not in TIES:
        raise ValueError(f'unknown ties {ties!r}: expected one of {", ".join(TIES)}')
    return ties


def check_test(test: str) -> str:
    """
    Check a test name.

    :param test: One of :data:`TESTS`.
    :return: ``test`` unchanged.
    :raises ValueError: If ``test`` is not one of :data:`TESTS`.
    """
    if not isinstance(test, str) or test not in TESTS:
        raise ValueError(f'unknown test {test!r}: expected one of {", ".join(TESTS)}')
    return test
