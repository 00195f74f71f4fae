"""
Reference forms of the continual-improvement tests, the oracles the production kernels are
checked against (they are not used by the supervisor).

The earlier returns come as a ``(K, Mmax)`` float64 matrix padded with NaN, with ``counts[k]``
valid returns at the start of row ``k``: the definitions written as plainly as numpy allows,
rather than as fast. Formerly in :mod:`ctrlz_ros.core.statistics`.
"""

import math
from typing import Callable, Dict, Optional, Tuple

import numpy as np

from ctrlz_ros.core.statistics import check_test, check_ties, ReturnsError, validate_returns

_EPS = float(np.finfo(np.float64).eps)


def padded(rows):
    """Return the (K, Mmax) NaN-padded matrix and counts of a list of 1-D samples."""
    width = max((len(row) for row in rows), default=0)
    matrix = np.full((len(rows), width), np.nan)
    for k, row in enumerate(rows):
        matrix[k, :len(row)] = row
    return matrix, np.array([len(row) for row in rows], dtype=np.int64)


def history_matrix(history):
    """Return ``(ids, previous, counts, means)`` of a history, rows sorted, NaN-padded."""
    records = history.records()
    previous, counts = padded([np.sort(r.returns) for r in records])
    return (np.array([r.checkpoint_id for r in records], dtype=np.int64), previous, counts,
            np.array([r.mean for r in records]))


def pooled(rows):
    """Return the pooled (values, rows) form of a list of 1-D samples, sorted by value."""
    values = np.concatenate(rows)
    labels = np.concatenate([np.full(len(row), k) for k, row in enumerate(rows)])
    order = np.argsort(values, kind='stable')
    return values[order], labels[order]


def _check_previous(previous, counts, check: bool) -> Tuple[np.ndarray, np.ndarray]:
    """
    Check the padded matrix of earlier returns.

    :param check: False skips the content checks (not the conversions) for a caller that
        already guarantees them, such as the history.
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


def rho_mann_whitney(current, previous, counts, *, check: bool = True,
                     ties: str = 'half') -> np.ndarray:
    """
    The Mann-Whitney rho (the definition, ties counting one half or, with ``ties='zero'``,
    nothing as in the paper's eq. 1, is in :func:`ctrlz_ros.core.statistics.rho_mann_whitney_rows`)
    of ``current`` against each row of the ``(K, Mmax)`` NaN-padded ``previous``
    (``counts[k]`` valid returns per row), by one ``np.searchsorted`` of the whole matrix per
    side: a form independent of the production kernel's pooled rows.
    :raises ReturnsError: If the inputs are invalid.
    """
    check_ties(ties)
    current = validate_returns(current, name='current')
    previous, counts = _check_previous(previous, counts, check)
    n = current.size
    width = previous.shape[1]
    current.sort()
    # For an earlier return p: #(c > p) = n - right, #(c == p) = right - left, so its share of
    # 2U is 2n - (left + right). NaN padding sorts after everything: left = right = n, share 0.
    left = np.searchsorted(current, previous, side='left')
    right = np.searchsorted(current, previous, side='right')
    if ties == 'zero':  # #(c > p) alone, doubled to keep one denominator
        left = right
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
    mu, sigma = mean_c - mean_p, np.sqrt(var_c + var_p)
    # Phi(mu / sigma) one value at a time; sigma = 0 compares the means.
    return np.array([0.5 + 0.5 * np.sign(m) if s == 0.0
                     else 0.5 * math.erfc(-m / s / math.sqrt(2.0))
                     for m, s in zip(mu.tolist(), sigma.tolist())])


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


def rho(test: str, current, previous, counts, *, check: bool = True,
        ties: str = 'half') -> np.ndarray:
    """
    Compute rho of the current evaluation against ``K`` earlier ones with the named test.

    :param test: One of :data:`TESTS`: ``'mann_whitney'`` (:func:`rho_mann_whitney`),
        ``'gaussian'`` (:func:`rho_gaussian`) or ``'mean'`` (:func:`rho_mean`).
    :param current: The current evaluation's returns, 1-D.
    :param previous: ``(K, Mmax)`` float64 earlier returns, each row NaN-padded after
        ``counts[k]`` valid returns (unequal sample sizes allowed).
    :param counts: ``(K,)`` integer number of valid returns per row.
    :param check: False skips checking ``previous`` and ``counts``.
    :param ties: How Mann-Whitney counts ties (``half`` or ``zero``); the others ignore it.
    :return: ``(K,)`` float64 rho values in ``[0, 1]``; empty if ``K == 0``.
    :raises ValueError: If ``test`` is unknown.
    :raises ReturnsError: If the returns are invalid for the test.
    """
    check_ties(ties)
    if check_test(test) == 'mann_whitney':
        return rho_mann_whitney(current, previous, counts, check=check, ties=ties)
    return _DISPATCH[test](current, previous, counts, check=check)


def rho_pair(test: str, current, previous, *, ties: str = 'half') -> float:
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
    return float(rho(test, current, previous[None, :], np.array([previous.size]),
                     ties=ties)[0])
