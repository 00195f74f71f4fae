"""
The continual-improvement test of Ctrl-Z: rho of one evaluation against earlier ones.

rho estimates ``P(R_curr > R_prev)``, the probability that the current policy's evaluation
returns are stochastically greater than those of an earlier checkpoint. Ctrl-Z rejects the
hypothesis of continual improvement when ``min(rho) < threshold`` over every earlier checkpoint.

All functions compare one current evaluation against ``K`` earlier evaluations at once. In the
generic form (:func:`rho` and the three ``rho_<test>`` functions) the earlier returns come as a
``(K, Mmax)`` float64 matrix padded with NaN, with ``counts[k]`` valid returns at the start of
row ``k``, so evaluations of unequal size can be compared in one vectorised call.

A decision against a long history is faster from summaries kept up to date as checkpoints
arrive: the pooled, sorted returns for Mann-Whitney (:func:`rho_mann_whitney_pooled`), and the
:func:`moments` of each evaluation for the Gaussian and mean tests
(:func:`rho_gaussian_from_moments`, :func:`rho_mean_from_means`). They give the same rho.
:class:`ctrlz_ros.history.History` maintains both forms.

Pure numpy and the standard library: no rclpy, no torch, no scipy.
"""

import math
from typing import Callable, Dict, Optional, Tuple

import numpy as np

from ctrlz_msgs_py.records import MAX_ABS_RETURN

__all__ = [
    'TESTS',
    'check_test',
    'ReturnsError',
    'validate_returns',
    'rho',
    'rho_mann_whitney',
    'rho_gaussian',
    'rho_mean',
    'rho_pair',
    'moments',
    'rho_mann_whitney_pooled',
    'rho_gaussian_from_moments',
    'rho_mean_from_means',
]

#: Names of the available tests, as accepted by :func:`rho`.
TESTS = ('mann_whitney', 'gaussian', 'mean')

_SQRT2 = math.sqrt(2.0)
_EPS = float(np.finfo(np.float64).eps)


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


def _check_previous(previous, counts, check: bool) -> Tuple[np.ndarray, np.ndarray]:
    """
    Check the padded matrix of earlier returns.

    :param check: False skips the content checks (not the conversions) for a caller that
        already guarantees them, such as :class:`ctrlz_ros.history.History`.
    :return: ``(previous, counts)`` as float64 and integer arrays.
    :raises ReturnsError: If the shapes disagree, a count is out of range, a valid entry is
        not finite or a padding entry is not NaN.
    """
    previous = np.asarray(previous, dtype=np.float64)
    counts = np.asarray(counts)
    if not check:
        return previous, counts
    if previous.ndim != 2:
        raise ReturnsError(f'previous must be a (K, Mmax) matrix, got shape {previous.shape}')
    if counts.shape != (previous.shape[0],):
        raise ReturnsError(
            f'counts must have shape ({previous.shape[0]},), got {counts.shape}')
    if counts.dtype.kind not in 'iu':
        raise ReturnsError(f'counts must be integers, got dtype {counts.dtype}')
    width = previous.shape[1]
    if counts.size and (counts.min() < 1 or counts.max() > width):
        row = int(np.flatnonzero((counts < 1) | (counts > width))[0])
        raise ReturnsError(
            f'counts[{row}] = {int(counts[row])} is outside [1, {width}]')
    valid = _valid_mask(previous, counts)
    # Valid entries must be finite and padding must be NaN: the Mann-Whitney count relies on
    # NaN sorting after every real return, the means on the mask.
    bad = np.isnan(previous) == valid
    if bad.any():
        row, column = (int(i) for i in np.argwhere(bad)[0])
        if valid[row, column]:
            raise ReturnsError(f'previous row {row} holds NaN at index {column}')
        raise ReturnsError(
            f'previous row {row} must be NaN-padded after {int(counts[row])} returns, '
            f'found {previous[row, column]!r} at index {column}')
    infinite = np.isinf(previous)
    if infinite.any():
        row, column = (int(i) for i in np.argwhere(infinite)[0])
        raise ReturnsError(f'previous row {row} holds inf at index {column}')
    return previous, counts


def _valid_mask(previous: np.ndarray, counts: np.ndarray) -> np.ndarray:
    """Return the boolean mask of real returns (not padding) in ``previous``."""
    return np.arange(previous.shape[1]) < counts[:, None]


def rho_mann_whitney(current, previous, counts, *, check: bool = True) -> np.ndarray:
    """
    Compute the Mann-Whitney rho of the current evaluation against each earlier one.

    ``rho = P(C > P) + 0.5 P(C = P) = U / (n m)``, with ``U`` the Mann-Whitney U statistic of the
    current returns ``C`` (``n`` of them) against an earlier evaluation ``P`` (``m`` returns).

    Deviation from the paper: its eq. (1) counts only ``C > P`` and so gives rho = 0 for two
    identical evaluations (e.g. a solved InvertedPendulum returning 1000 in every episode),
    which would trigger a pointless revert. Here ties count one half, as in the U statistic
    (and rliable's probability of improvement): identical evaluations give rho = 0.5.

    Vectorised: ``np.searchsorted`` of the whole matrix into the sorted current returns (once
    per side, for ties), no Python loop over checkpoints. Rows need not be sorted, but sorted
    rows (as :class:`ctrlz_ros.history.History` keeps them) search about twice as fast. For
    repeated decisions against a long history, :func:`rho_mann_whitney_pooled` is faster still.

    :param current: The current evaluation's returns, 1-D.
    :param previous: ``(K, Mmax)`` earlier returns, each row NaN-padded after ``counts[k]``.
    :param counts: ``(K,)`` integer number of valid returns per row, each in ``[1, Mmax]``.
    :param check: False skips checking ``previous`` and ``counts`` (trusted callers only).
    :return: ``(K,)`` float64 rho values in ``[0, 1]``.
    :raises ReturnsError: If the inputs are invalid.
    """
    current = validate_returns(current, name='current')
    previous, counts = _check_previous(previous, counts, check)
    n = current.size
    width = previous.shape[1]
    current.sort()
    # For an earlier return p: #(c > p) = n - right, #(c == p) = right - left, so its share of
    # 2U is 2n - (left + right). NaN padding sorts after everything: left = right = n, share 0.
    left = np.searchsorted(current, previous, side='left')
    right = np.searchsorted(current, previous, side='right')
    twice_u = 2 * n * width - (left.sum(axis=1) + right.sum(axis=1))
    # Integer numerator and denominator: equal rationals give bit-equal rho, so ties in the
    # minimum are exact.
    return twice_u / (2.0 * n * counts)


def _row_stats(previous: np.ndarray, counts: np.ndarray, *, var: bool = False,
               scale: bool = False) -> Tuple[np.ndarray, Optional[np.ndarray],
                                              Optional[np.ndarray]]:
    """
    Return per-row mean, sample variance (ddof=1) and max absolute return.

    The variance and scale are None unless asked for. Sums are taken shifted by each row's
    first return, so that a constant row gives its value and zero variance exactly: no
    rounding residue turns sigma = 0 into a tiny sigma, or equal means into unequal ones.
    """
    if previous.shape[0] == 0:
        empty = np.zeros(0)
        return empty, (empty if var else None), (empty if scale else None)
    valid = _valid_mask(previous, counts)
    shift = previous[:, 0]
    deviation = np.where(valid, previous - shift[:, None], 0.0)
    offset = deviation.sum(axis=1) / counts
    mean = shift + offset
    variance = None
    if var:
        centred = np.where(valid, deviation - offset[:, None], 0.0)
        variance = np.einsum('ij,ij->i', centred, centred) / (counts - 1)
    largest = None
    if scale:
        largest = np.where(valid, np.abs(previous), 0.0).max(axis=1)
    return mean, variance, largest


def _sample_stats(current: np.ndarray, **wanted) -> Tuple[float, Optional[float],
                                                          Optional[float]]:
    """Return :func:`_row_stats` of one 1-D sample, as floats."""
    stats = _row_stats(current[None, :], np.array([current.size]), **wanted)
    return tuple(None if value is None else float(value[0]) for value in stats)


def _normal_cdf(z: np.ndarray) -> np.ndarray:
    """
    Standard normal CDF, ``Phi(z) = erfc(-z / sqrt 2) / 2``.

    ``math.erfc`` over a plain list: accurate to double precision in both tails (rho near 0
    is where the threshold bites) and, for the K values of one decision, far cheaper than
    ``np.vectorize``; no scipy needed.
    """
    scaled = (z * (-1.0 / _SQRT2)).tolist()
    return 0.5 * np.fromiter(map(math.erfc, scaled), dtype=np.float64, count=len(scaled))


def rho_gaussian(current, previous, counts, *, check: bool = True) -> np.ndarray:
    """
    Compute the Gaussian rho of the current evaluation against each earlier one.

    Each evaluation is fitted with a normal distribution, and
    ``rho = P(C > P) = 1 - Phi(-mu / sigma)`` with ``mu = mean(c) - mean(p)`` and
    ``sigma^2 = var(c) + var(p)`` (sample variances, ddof=1), as in the paper's Method.

    ``sigma = 0`` (both evaluations constant) is defined as the limit of a comparison of
    means: rho = 1 if ``mu > 0``, 0.5 if ``mu == 0``, 0 if ``mu < 0``.

    :param current: The current evaluation's returns, 1-D, at least 2 of them.
    :param previous: ``(K, Mmax)`` earlier returns, each row NaN-padded after ``counts[k]``.
    :param counts: ``(K,)`` valid returns per row, each at least 2.
    :param check: False skips checking ``previous`` and ``counts`` (trusted callers only);
        the at-least-2 check is always made.
    :return: ``(K,)`` float64 rho values in ``[0, 1]``.
    :raises ReturnsError: If the inputs are invalid or an evaluation has fewer than 2 returns
        (the sample variance needs 2).
    """
    current = validate_returns(current, name='current')
    if current.size < 2:
        raise ReturnsError(
            'the gaussian test needs at least 2 returns per evaluation (sample variance), '
            f'current has {current.size}')
    previous, counts = _check_previous(previous, counts, check)
    if counts.size and counts.min() < 2:
        row = int(np.argmin(counts))
        raise ReturnsError(
            'the gaussian test needs at least 2 returns per evaluation (sample variance), '
            f'previous row {row} has {int(counts[row])}')
    mean_c, var_c, _ = _sample_stats(current, var=True)
    mean_p, var_p, _ = _row_stats(previous, counts, var=True)
    return _gaussian(mean_c - mean_p, np.sqrt(var_c + var_p))


def rho_mean(current, previous, counts, *, check: bool = True) -> np.ndarray:
    """
    Compare mean returns: the paper's naive baseline.

    rho = 1 if ``mean(c) > mean(p)``, 0.5 if the means are equal, 0 if ``mean(c)`` is lower.
    Means that differ by no more than their floating-point summation error (about
    ``m * eps * max|return|``) count as equal, so that the same returns in another order give
    0.5 rather than 0 or 1 by rounding.

    :param current: The current evaluation's returns, 1-D.
    :param previous: ``(K, Mmax)`` earlier returns, each row NaN-padded after ``counts[k]``.
    :param counts: ``(K,)`` integer number of valid returns per row.
    :param check: False skips checking ``previous`` and ``counts`` (trusted callers only).
    :return: ``(K,)`` float64 values in ``{0, 0.5, 1}``.
    :raises ReturnsError: If the inputs are invalid.
    """
    current = validate_returns(current, name='current')
    previous, counts = _check_previous(previous, counts, check)
    mean_c, _, scale_c = _sample_stats(current, scale=True)
    mean_p, _, scale_p = _row_stats(previous, counts, scale=True)
    mu = mean_c - mean_p
    tolerance = (2.0 * _EPS) * (np.maximum(counts, current.size) + 1) * np.maximum(scale_p,
                                                                                   scale_c)
    return np.where(np.abs(mu) <= tolerance, 0.5, np.where(mu > 0.0, 1.0, 0.0))


def moments(returns) -> Tuple[float, float]:
    """
    Return the mean and sample variance (ddof=1) of one evaluation.

    Both are sums of the returns less their minimum, taken with :func:`math.fsum` (correctly
    rounded), so they depend on the returns as a multiset only: the same returns in any order
    give bit-identical moments, and constant returns give their value and a variance of exactly
    0. :class:`ctrlz_ros.history.History` and :func:`ctrlz_ros.decision.decide` both use this,
    so identical evaluations compare as exactly equal.

    :param returns: The returns of one evaluation, 1-D.
    :return: ``(mean, variance)``; the variance is NaN for a single return.
    :raises ReturnsError: If the returns are invalid.
    """
    values = validate_returns(returns)
    size = values.size
    low = float(values.min())
    deviation = values - low
    offset = math.fsum(deviation.tolist()) / size
    mean = low + offset
    if size < 2:
        return mean, math.nan
    variance = math.fsum(np.square(deviation - offset).tolist()) / (size - 1)
    return mean, variance


def rho_mann_whitney_pooled(current, values, rows, counts, *,
                            check: bool = True) -> np.ndarray:
    """
    Compute the Mann-Whitney rho as :func:`rho_mann_whitney`, from the pooled earlier returns.

    The earlier evaluations come as one sorted array of all their returns, ``values``, with
    ``rows[j]`` the evaluation ``values[j]`` belongs to. Then the rank of every earlier return
    among the current ones is a run of equal levels and the per-evaluation U a weighted
    bincount:
    ``O(N + n log N)`` without data-dependent branches, several times faster than searching
    each earlier return (:func:`rho_mann_whitney`, whose binary searches mispredict).
    :meth:`ctrlz_ros.history.History.pooled` keeps this form up to date.

    :param current: The current evaluation's returns, 1-D.
    :param values: ``(N,)`` float64 earlier returns, sorted ascending, all finite.
    :param rows: ``(N,)`` integer evaluation index of each value, in ``[0, K)``.
    :param counts: ``(K,)`` number of values per evaluation (``bincount(rows)``), each >= 1.
    :param check: False skips checking ``values``, ``rows`` and ``counts`` (trusted callers).
    :return: ``(K,)`` float64 rho values in ``[0, 1]``, bit-equal to :func:`rho_mann_whitney`.
    :raises ReturnsError: If the inputs are invalid.
    """
    current = validate_returns(current, name='current')
    values = np.asarray(values, dtype=np.float64)
    rows = np.asarray(rows)
    counts = np.asarray(counts)
    if check:
        _check_pooled(values, rows, counts)
    n = current.size
    size = values.size
    # With the current returns' 2n insertion points in the sorted pool (left and right, for
    # ties), values[j]'s level #(points <= j) = #(c < values[j]) + #(c <= values[j]) is a step
    # function of j: the points cut the pool into 2n + 1 runs of levels 0, 1, ..., 2n. np.repeat
    # writes those runs directly (a vectorised fill), where a cumulative sum of marks was a
    # sequential pass; the per-evaluation sums of levels are then one weighted bincount.
    bounds = np.empty(2 * n + 2, dtype=np.intp)
    bounds[0], bounds[-1] = 0, size
    bounds[1:n + 1] = values.searchsorted(current, side='left')
    bounds[n + 1:-1] = values.searchsorted(current, side='right')
    bounds[1:-1].sort()
    runs = bounds[1:] - bounds[:-1]
    levels = (_LEVELS[:2 * n + 1] if 2 * n < _LEVELS.size
              else np.arange(2 * n + 1, dtype=np.float64)).repeat(runs)
    # Integer-valued float64 sums (exact below 2**53), so equal rationals give bit-equal rho.
    summed = np.bincount(rows, weights=levels, minlength=counts.size)
    # Each earlier return's share of 2U is 2n - (#(c < p) + #(c <= p)); see rho_mann_whitney.
    return (2.0 * n * counts - summed) / (2.0 * n * counts)


#: Run levels 0, 1, 2, ... as float64, for the usual evaluation sizes (2n + 1 of them).
_LEVELS = np.arange(1025, dtype=np.float64)


def _check_pooled(values: np.ndarray, rows: np.ndarray, counts: np.ndarray) -> None:
    """Check the pooled form of earlier returns; see :func:`rho_mann_whitney_pooled`."""
    if values.ndim != 1 or rows.shape != values.shape:
        raise ReturnsError(
            f'values and rows must be 1-D of one length, got {values.shape} and {rows.shape}')
    if counts.ndim != 1 or counts.dtype.kind not in 'iu' or rows.dtype.kind not in 'iu':
        raise ReturnsError('rows and counts must be 1-D integer arrays')
    if not np.isfinite(values).all():
        index = int(np.flatnonzero(~np.isfinite(values))[0])
        raise ReturnsError(f'values holds {values[index]!r} at index {index}')
    if values.size > 1 and (values[1:] < values[:-1]).any():
        raise ReturnsError('values must be sorted ascending')
    if rows.size and (rows.min() < 0 or rows.max() >= counts.size):
        raise ReturnsError(f'rows must lie in [0, {counts.size})')
    if not np.array_equal(np.bincount(rows, minlength=counts.size), counts) or (
            counts.size and counts.min() < 1):
        raise ReturnsError('counts must be bincount(rows), each at least 1')


def rho_gaussian_from_moments(mean: float, variance: float, means, variances) -> np.ndarray:
    """
    Compute the Gaussian rho as :func:`rho_gaussian`, from means and sample variances.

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
    result = _normal_cdf(z)
    if degenerate.any():
        result[degenerate] = 0.5 + 0.5 * np.sign(mu[degenerate])
    return result


def rho_mean_from_means(mean: float, means) -> np.ndarray:
    """
    Compare mean returns as :func:`rho_mean`, from the means themselves.

    Exact comparison: means from :func:`moments` are bit-identical for identical evaluations,
    so no rounding tolerance is needed (this can differ from :func:`rho_mean` only for means
    closer than their rounding error).

    :param mean: The current evaluation's mean return.
    :param means: ``(K,)`` earlier evaluations' mean returns.
    :return: ``(K,)`` float64 values in ``{0, 0.5, 1}``.
    """
    means = np.asarray(means, dtype=np.float64)
    return 0.5 + 0.5 * np.sign(mean - means)


_DISPATCH: Dict[str, Callable[..., np.ndarray]] = {
    'mann_whitney': rho_mann_whitney,
    'gaussian': rho_gaussian,
    'mean': rho_mean,
}


def check_test(test: str) -> str:
    """
    Check a test name.

    :param test: One of :data:`TESTS`.
    :return: ``test`` unchanged.
    :raises ValueError: If ``test`` is not one of :data:`TESTS`.
    """
    if not isinstance(test, str) or test not in _DISPATCH:
        raise ValueError(f'unknown test {test!r}: expected one of {", ".join(TESTS)}')
    return test


def rho(test: str, current, previous, counts, *, check: bool = True) -> np.ndarray:
    """
    Compute rho of the current evaluation against ``K`` earlier ones with the named test.

    :param test: One of :data:`TESTS`: ``'mann_whitney'`` (:func:`rho_mann_whitney`),
        ``'gaussian'`` (:func:`rho_gaussian`) or ``'mean'`` (:func:`rho_mean`).
    :param current: The current evaluation's returns, 1-D.
    :param previous: ``(K, Mmax)`` float64 earlier returns, each row NaN-padded after
        ``counts[k]`` valid returns (unequal sample sizes allowed).
    :param counts: ``(K,)`` integer number of valid returns per row.
    :param check: False skips checking ``previous`` and ``counts``, for a caller that
        guarantees them (a :meth:`ctrlz_ros.history.History.matrix`).
    :return: ``(K,)`` float64 rho values in ``[0, 1]``; empty if ``K == 0``.
    :raises ValueError: If ``test`` is unknown.
    :raises ReturnsError: If the returns are invalid for the test.
    """
    return _DISPATCH[check_test(test)](current, previous, counts, check=check)


def rho_pair(test: str, current, previous) -> float:
    """
    Compute rho of one current evaluation against one earlier evaluation.

    :param test: One of :data:`TESTS`.
    :param current: The current evaluation's returns, 1-D.
    :param previous: The earlier evaluation's returns, 1-D.
    :return: rho as a float in ``[0, 1]``.
    :raises ValueError: If ``test`` is unknown.
    :raises ReturnsError: If the returns are invalid for the test.
    """
    check_test(test)
    previous = validate_returns(previous, name='previous')
    return float(rho(test, current, previous[None, :], np.array([previous.size]))[0])
