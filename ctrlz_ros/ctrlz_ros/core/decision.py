"""
The Ctrl-Z decision: test the current evaluation against every earlier checkpoint, and revert.

Following Algorithm 1 of the paper, rho is computed for the current policy against each
checkpoint in the history; if ``min(rho) < threshold`` the hypothesis of continual improvement
is rejected and the policy reverts to the checkpoint of the minimum, the one with the widest
margin over the current policy.

Pure numpy and the standard library: no rclpy, no torch.
"""

from dataclasses import dataclass
import math
from numbers import Real
from typing import AbstractSet, Optional, Tuple

import numpy as np

from ctrlz_ros.core.config import DEFAULT_THRESHOLD
from ctrlz_ros.core.history import History
from ctrlz_ros.core.statistics import (
    check_test, check_ties, moments, moments_of_valid, ReturnsError, rho_gaussian_from_moments,
    rho_mann_whitney_rows, rho_mann_whitney_sorted, rho_mean_from_means, validate_returns)

__all__ = ['Decision', 'decide', 'check_threshold', 'rho_against_history']


@dataclass(frozen=True)
class Decision:
    """
    The outcome of testing one evaluation against the history.

    :ivar checkpoint_id: The checkpoint whose evaluation was tested.
    :ivar revert: True if ``min_rho < threshold``: revert to ``target_id``.
    :ivar target_id: The checkpoint to revert to; None unless ``revert``.
    :ivar min_rho: The smallest rho against an earlier checkpoint; None if none was compared.
    :ivar threshold: The significance threshold used.
    :ivar test: The test used, one of :data:`ctrlz_ros.core.statistics.TESTS`.
    :ivar compared: How many earlier checkpoints were compared.
    :ivar reason: A sentence saying why, for logs and diagnostics.
    :ivar argmin_id: The checkpoint of ``min_rho`` (after tie-breaks), also when not
        reverting; None if none was compared.
    :ivar current_mean: The mean return of the tested evaluation.
    :ivar retired: How many held checkpoints were left out of the test because they were
        reverted to ``max_reverts_per_checkpoint`` times already (0: the paper's rule).
    """

    checkpoint_id: int
    revert: bool
    target_id: Optional[int]
    min_rho: Optional[float]
    threshold: float
    test: str
    compared: int
    reason: str
    argmin_id: Optional[int] = None
    current_mean: Optional[float] = None
    retired: int = 0


def check_threshold(threshold) -> float:
    """
    Check a significance threshold.

    :return: ``threshold`` as a float.
    :raises ValueError: If ``threshold`` is not a real number in ``[0, 1]``.
    """
    if isinstance(threshold, bool) or not isinstance(threshold, (Real, np.floating,
                                                                 np.integer)):
        raise ValueError(f'threshold must be a number in [0, 1], got {threshold!r}')
    threshold = float(threshold)
    if not 0.0 <= threshold <= 1.0:  # also rejects NaN
        raise ValueError(f'threshold must be in [0, 1], got {threshold!r}')
    return threshold


def rho_against_history(test: str, returns, history: History, *,
                        exclude_id: Optional[int] = None, ties: str = 'half'
                        ) -> Tuple[np.ndarray, np.ndarray, np.ndarray]:
    """
    Compute rho of an evaluation against every checkpoint in a history.

    Uses the history's maintained summaries (sorted returns, moments), never a rebuilt matrix.
    :func:`decide` needs only the minimum and computes less (see there).

    :param test: One of :data:`ctrlz_ros.core.statistics.TESTS`.
    :param returns: The current evaluation's returns, 1-D.
    :param history: The earlier checkpoints.
    :param exclude_id: A checkpoint to leave out (the current one, if already added).
    :param ties: How Mann-Whitney counts ties, one of :data:`~ctrlz_ros.core.statistics.TIES`
        (the other tests ignore it).
    :return: ``(ids, rho, means)``: the ids compared, ascending, their rho, and their mean
        returns.
    :raises ValueError: If ``test`` or ``ties`` is unknown.
    :raises ReturnsError: If the returns are invalid for the test.
    """
    check_test(test)
    check_ties(ties)
    current = validate_returns(returns, min_size=2 if test == 'gaussian' else 1)
    ids, counts, means = history.summary()
    keep, _ = _kept(ids, history, exclude_id)
    if test == 'mann_whitney':
        result = rho_mann_whitney_rows(current, history.values(), counts, ties)
    else:
        result = _rho_from_moments(test, moments(current), history, keep)
    if keep is not None:
        return ids[keep], result[keep], means[keep]
    return ids, result, means


def _kept(ids: np.ndarray, history: History, exclude_id: Optional[int],
          retired: AbstractSet[int] = frozenset()) -> Tuple[Optional[np.ndarray], int]:
    """:return: The mask of rows compared (None for all of them), and how many held
        checkpoints other than ``exclude_id`` it leaves out as retired."""
    keep = None
    if exclude_id is not None and exclude_id in history:
        keep = ids != exclude_id
    held = [cid for cid in retired if cid in history and cid != exclude_id]
    if held:
        out = np.isin(ids, held, invert=True)
        keep = out if keep is None else keep & out
    return keep, len(held)


def _rho_from_moments(test: str, current_moments: Tuple[float, float], history: History,
                      keep: Optional[np.ndarray]) -> np.ndarray:
    """:return: rho of the gaussian or mean test against every row (O(K))."""
    ids, counts, means = history.summary()
    if test == 'mean':
        return rho_mean_from_means(current_moments[0], means)
    variances = history.moments()[1]
    compared = np.ones(ids.size, bool) if keep is None else keep
    single = compared & (counts < 2)
    if single.any():
        raise ReturnsError(
            'the gaussian test needs at least 2 returns per evaluation (sample variance); '
            f'checkpoint(s) {", ".join(str(i) for i in ids[single])} have 1')
    return rho_gaussian_from_moments(current_moments[0], current_moments[1], means,
                                     np.where(compared, variances, 0.0))


def _mann_whitney_candidates(current: np.ndarray, history: History,
                             keep: Optional[np.ndarray],
                             ties: str = 'half') -> Tuple[np.ndarray, np.ndarray]:
    """
    Return the rows that can hold the minimum Mann-Whitney rho, and their exact rho.

    rho = 0 exactly against an evaluation whose lowest return is above every current one (with
    ``ties='zero'``: at or above), and rho = 1 exactly against one whose highest is below every
    current one; against any other (the evaluations that overlap the current one)
    0 < rho < 1. So the minimum is 0 with every row of the first kind tied there, or else among
    the overlapping rows (computed exactly, ``O(m log n)`` each), or else 1 everywhere. Every
    other row's rho is strictly above the minimum, so the decision is the one all rows give, at
    ``O(K)`` vector comparisons plus the overlapping rows' returns.
    """
    lows, highs = history.bounds()
    # current is validated (decide): sorted once here, for its ends and the exact rho.
    ordered = np.sort(current)
    # Comparisons with NaN-free bounds; the current returns are finite.
    # With ties counting zero, rho = 0 already when no current return exceeds the lowest.
    below = lows >= ordered[-1] if ties == 'zero' else lows > ordered[-1]
    if keep is not None:
        below &= keep
    rows = np.flatnonzero(below)
    if rows.size:
        return rows, np.zeros(rows.size)
    overlap = highs >= ordered[0]  # not entirely below the current returns
    if keep is not None:
        overlap &= keep
    rows = np.flatnonzero(overlap)
    if rows.size == 0:
        rows = np.flatnonzero(keep) if keep is not None else np.arange(lows.size)
        return rows, np.ones(rows.size)
    counts = history.summary()[1]
    # rows ascend (flatnonzero); a run of them reads the history's buffer as one slice.
    first, last = int(rows[0]), int(rows[-1])
    run = slice(first, last + 1) if last - first + 1 == rows.size else rows
    return rows, rho_mann_whitney_sorted(ordered, history.values(run), counts[rows], ties)


# Long on purpose: Algorithm 1's test in its steps; each test's kernel is elsewhere.
def decide(checkpoint_id: int, returns, history: History, *, test: str = 'mann_whitney',
           threshold: float = DEFAULT_THRESHOLD,
           retired: AbstractSet[int] = frozenset(), ties: str = 'half') -> Decision:
    """
    Decide whether the current evaluation rejects the hypothesis of continual improvement.

    The evaluation is compared against every checkpoint in ``history`` (an entry with the same
    id is ignored: the caller adds the current checkpoint after deciding). It reverts iff
    ``min rho < threshold``, strictly, so a threshold of 0 never reverts.

    The target is the argmin of rho. rho saturates (every current return below every earlier
    one gives rho = 0 against many checkpoints), so ties in the minimum go to the higher mean
    return, making a collapse revert to the best earlier checkpoint rather than the oldest;
    remaining ties go to the newest id.

    Work per decision, for ``K`` checkpoints held and ``n`` current returns: ``O(n log n + K)``
    vector operations, plus for Mann-Whitney ``O(V log n)`` for the ``V`` returns of the
    evaluations whose range overlaps the current one (at most all ``N`` held returns, when
    every evaluation overlaps; see :func:`_mann_whitney_candidates`).

    :param checkpoint_id: The current checkpoint's id.
    :param returns: Its evaluation's episode returns, 1-D, finite.
    :param history: The earlier checkpoints.
    :param test: One of :data:`ctrlz_ros.core.statistics.TESTS`.
    :param threshold: The significance threshold, in ``[0, 1]``.
    :param retired: Checkpoints left out of the test and never a target (the revert cap,
        ours: see :class:`~.supervision.Supervision`); empty: the paper's rule.
    :param ties: How Mann-Whitney counts ties: ``half`` (ours) or ``zero`` (the paper's
        eq. 1); the Gaussian and mean tests ignore it.
    :return: The :class:`Decision`.
    :raises ValueError: If ``test``, ``threshold`` or ``ties`` is invalid.
    :raises TypeError: If ``checkpoint_id`` is not an integer.
    :raises ReturnsError: If the returns are invalid for the test.
    """
    check_test(test)
    check_ties(ties)
    threshold = check_threshold(threshold)
    if isinstance(checkpoint_id, (bool, np.bool_)) or not isinstance(
            checkpoint_id, (int, np.integer)):
        raise TypeError(f'checkpoint_id must be an integer, got {checkpoint_id!r}')
    checkpoint_id = int(checkpoint_id)
    current = validate_returns(returns, min_size=2 if test == 'gaussian' else 1)
    current_moments = moments_of_valid(current)
    current_mean = current_moments[0]
    all_ids, _, all_means = history.summary()
    keep, n_retired = _kept(all_ids, history, checkpoint_id, retired)
    compared = int(all_ids.size if keep is None else np.count_nonzero(keep))
    if compared == 0:
        return Decision(checkpoint_id, False, None, None, threshold, test, 0,
                        f'every earlier checkpoint retired ({n_retired})' if n_retired
                        else 'no earlier checkpoint', current_mean=current_mean,
                        retired=n_retired)

    if test == 'mann_whitney':
        rows, rhos = _mann_whitney_candidates(current, history, keep, ties)
    else:
        rows = np.arange(all_ids.size) if keep is None else np.flatnonzero(keep)
        rhos = _rho_from_moments(test, current_moments, history, keep)[rows]
    ids, means = all_ids[rows], all_means[rows]
    min_rho = float(rhos.min())
    if not (math.isfinite(min_rho) and np.isfinite(means).all()):
        # Bounded returns never get here; refuse rather than crash on an empty argmax.
        raise ReturnsError(f'non-finite rho or mean against the history (min rho {min_rho})')
    tied = np.flatnonzero(rhos == min_rho)
    if tied.size > 1:
        tied = tied[means[tied] == means[tied].max()]
    # rows ascend, and so do their ids: the newest of the tied is the last.
    row = int(tied[-1])
    argmin_id = int(ids[row])
    revert = min_rho < threshold
    rho_text, threshold_text = _numbers(min_rho, threshold)
    if revert:
        reason = (f'rho {rho_text} < {threshold_text} against checkpoint {argmin_id} '
                  f'(mean {means[row]:.1f} vs current {current_mean:.1f})')
    else:
        reason = (f'min rho {rho_text} >= {threshold_text} (against checkpoint {argmin_id}, '
                  f'of {compared} compared)')
    if n_retired:
        reason += f'; {n_retired} retired'
    return Decision(checkpoint_id, revert, argmin_id if revert else None, min_rho, threshold,
                    test, compared, reason, argmin_id=argmin_id, current_mean=current_mean,
                    retired=n_retired)


def _numbers(rho_value: float, threshold: float) -> Tuple[str, str]:
    # Three significant digits (0.0312, 0.1), more where that would print rho 0.1 < 0.1.
    for digits in range(3, 18):
        texts = f'{rho_value:.{digits}g}', f'{threshold:.{digits}g}'
        if (texts[0] == texts[1]) == (rho_value == threshold):
            return texts
    return repr(rho_value), repr(threshold)
