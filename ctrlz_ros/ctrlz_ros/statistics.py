"""
The continual-improvement test of Ctrl-Z: rho of one evaluation against earlier ones.

rho estimates ``P(R_curr > R_prev)``, the probability that the current policy's evaluation
returns are stochastically greater than those of an earlier checkpoint. Ctrl-Z rejects the
hypothesis of continual improvement when ``min(rho) < threshold`` over every earlier checkpoint.

All functions compare one current evaluation against ``K`` earlier evaluations at once. The
earlier returns come as a ``(K, Mmax)`` float64 matrix padded with NaN, with ``counts[k]`` valid
returns at the start of row ``k``, so evaluations of unequal size can be compared in one
vectorised call. :class:`ctrlz_ros.history.History` keeps such a matrix up to date.

Pure numpy and the standard library: no rclpy, no torch, no scipy.
"""

import math
from typing import Callable, Dict, Optional, Tuple

import numpy as np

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

    Vectorised: one ``np.searchsorted`` of the whole matrix into the sorted current returns,
    no Python loop over checkpoints. Rows need not be sorted, but sorted rows (as
    :class:`ctrlz_ros.history.History` keeps them) make the search several times faster.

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
    return 0.5 * np.array([math.erfc(x) for x in scaled], dtype=np.float64)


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
    mu = mean_c - mean_p
    sigma = np.sqrt(var_c + var_p)
    degenerate = sigma == 0.0
    z = np.divide(mu, sigma, out=np.zeros_like(mu), where=~degenerate)
    result = _normal_cdf(z)
    if degenerate.any():
        result[degenerate] = 0.5 + 0.5 * np.sign(mu[degenerate])
    return result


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
