"""
The history of checkpoints and their evaluation returns that Ctrl-Z tests against.

A :class:`History` keeps every checkpoint (policy ``'all'``, the paper's default) or only the
best ``k`` by mean return (policy ``'best_k'``, which the paper suggests where storage is a
concern). Besides the :class:`Record` of each checkpoint it maintains, incrementally, the
arrays a decision needs, so that testing against 1000 checkpoints does not rebuild them from
Python lists each time:

- a NaN-padded ``(K, Mmax)`` matrix of returns (:meth:`History.matrix`), the input of
  :func:`ctrlz_ros.statistics.rho`;
- the pooled, sorted returns of all checkpoints (:meth:`History.pooled`), the input of
  :func:`ctrlz_ros.statistics.rho_mann_whitney_pooled`;
- per-checkpoint means and sample variances (:meth:`History.moments`).

Pure numpy and the standard library: no rclpy, no torch.
"""

from dataclasses import dataclass
from typing import Dict, Iterable, List, Optional, Set, Tuple

import numpy as np

from ctrlz_ros.statistics import moments, validate_returns

__all__ = [
    'POLICIES',
    'HistoryError',
    'DuplicateCheckpointError',
    'OutOfOrderCheckpointError',
    'Record',
    'History',
]

#: Retention policies accepted by :class:`History`.
POLICIES = ('all', 'best_k')

_INITIAL_ROWS = 16
_INITIAL_WIDTH = 8


class HistoryError(ValueError):
    """A checkpoint that cannot be added to the history."""


class DuplicateCheckpointError(HistoryError):
    """A checkpoint id that the history has already seen (held or evicted)."""


class OutOfOrderCheckpointError(HistoryError):
    """A checkpoint id lower than the highest one already seen."""


def _check_id(checkpoint_id) -> int:
    # bool is an int subclass; a True id is a bug upstream, not checkpoint 1.
    if isinstance(checkpoint_id, (bool, np.bool_)) or not isinstance(
            checkpoint_id, (int, np.integer)):
        raise TypeError(f'checkpoint_id must be an integer, got {checkpoint_id!r}')
    checkpoint_id = int(checkpoint_id)
    if checkpoint_id < 0:
        raise HistoryError(f'checkpoint_id must be >= 0, got {checkpoint_id}')
    return checkpoint_id


@dataclass(frozen=True, eq=False)
class Record:
    """
    One checkpoint's evaluation: its returns and their mean.

    :ivar checkpoint_id: The checkpoint's id, >= 0.
    :ivar returns: The evaluation's episode returns, a read-only 1-D float64 array in the
        order received.
    :ivar mean: Their mean, as :func:`ctrlz_ros.statistics.moments` computes it.
    :ivar env_step: The trainer's environment step at the checkpoint, if known.
    :ivar stamp: When the evaluation was received, in seconds (any clock; 0 if unknown).
    :ivar reevaluations: How many re-evaluations (after reverts to it) are pooled into
        ``returns``, after the first evaluation's.
    """

    checkpoint_id: int
    returns: np.ndarray
    mean: float
    env_step: Optional[int] = None
    stamp: float = 0.0
    reevaluations: int = 0

    def __post_init__(self):
        # Frozen means immutable: coerce the fields and make the array read-only, so a record
        # shared with the history cannot change under it.
        returns = validate_returns(self.returns)
        returns.setflags(write=False)
        object.__setattr__(self, 'checkpoint_id', _check_id(self.checkpoint_id))
        object.__setattr__(self, 'returns', returns)
        object.__setattr__(self, 'mean', float(self.mean))
        if self.env_step is not None:
            object.__setattr__(self, 'env_step', int(self.env_step))
        object.__setattr__(self, 'stamp', float(self.stamp))
        object.__setattr__(self, 'reevaluations', int(self.reevaluations))

    @classmethod
    def from_returns(cls, checkpoint_id: int, returns, env_step: Optional[int] = None,
                     stamp: float = 0.0) -> 'Record':
        """
        Create a record, computing the mean from the returns.

        :raises ctrlz_ros.statistics.ReturnsError: If the returns are invalid.
        """
        returns = validate_returns(returns)
        return cls(checkpoint_id, returns, moments(returns)[0], env_step, stamp)

    def __eq__(self, other):
        if not isinstance(other, Record):
            return NotImplemented
        return (self.checkpoint_id == other.checkpoint_id
                and np.array_equal(self.returns, other.returns)
                and self.mean == other.mean
                and self.env_step == other.env_step
                and self.stamp == other.stamp
                and self.reevaluations == other.reevaluations)

    __hash__ = None


class History:
    """
    The checkpoints Ctrl-Z compares the current evaluation against.

    Checkpoint ids must strictly increase over the life of the history, evicted ones included,
    so that a replayed or reordered message can never be mistaken for a new checkpoint.

    Retention policies:

    - ``'all'``: keep every checkpoint (the paper's default).
    - ``'best_k'``: keep the ``k`` checkpoints with the highest mean return. On equal means the
      newer checkpoint is kept (the older is evicted): the newer policy has had more training
      for the same performance. The checkpoint just added may itself be evicted, if it is
      strictly the worst.

    :param policy: One of :data:`POLICIES`.
    :param k: How many checkpoints ``'best_k'`` keeps, >= 1; must be None for ``'all'``.
    :raises ValueError: If ``policy`` or ``k`` is invalid.
    """

    def __init__(self, policy: str = 'all', k: Optional[int] = None):
        if policy not in POLICIES:
            raise ValueError(f'unknown policy {policy!r}: expected one of {", ".join(POLICIES)}')
        if policy == 'best_k':
            if isinstance(k, bool) or not isinstance(k, (int, np.integer)) or k < 1:
                raise ValueError(f"policy 'best_k' needs an integer k >= 1, got {k!r}")
            k = int(k)
        elif k is not None:
            raise ValueError(f"k applies only to policy 'best_k', got k={k!r} with {policy!r}")
        self._policy = policy
        self._k = k
        self._records: Dict[int, Record] = {}
        self._seen: Set[int] = set()
        self._last_id: Optional[int] = None
        # Row r of every array below is the r-th held checkpoint in ascending id order (ids
        # only ever increase, so adding appends). Pre-allocated, grown by doubling.
        self._size = 0
        self._ids = np.zeros(_INITIAL_ROWS, dtype=np.int64)
        self._previous = np.full((_INITIAL_ROWS, _INITIAL_WIDTH), np.nan)
        self._counts = np.zeros(_INITIAL_ROWS, dtype=np.int64)
        self._means = np.zeros(_INITIAL_ROWS)
        self._variances = np.zeros(_INITIAL_ROWS)
        # All held returns, sorted, with the row each belongs to.
        self._pooled_values = np.zeros(0)
        self._pooled_rows = np.zeros(0, dtype=np.intp)

    @classmethod
    def from_records(cls, records: Iterable[Record], policy: str = 'all',
                     k: Optional[int] = None, *, last_id: Optional[int] = None) -> 'History':
        """
        Rebuild a history, e.g. from :meth:`ctrlz_ros.store.HistoryStore.load` after a restart.

        The records are added in ascending id order (the order given does not matter), with
        their means recomputed from their returns; ``'best_k'`` evicts as it goes (stored files
        of ids that are not in :meth:`ids` afterwards can be deleted).

        :param records: The records to add.
        :param policy: The retention policy, as for :class:`History`.
        :param k: As for :class:`History`.
        :param last_id: The highest id the history had ever seen, if known (e.g. kept in the
            store's state), so that ids evicted before the restart stay rejected.
        :raises DuplicateCheckpointError: If two records share an id.
        :raises ValueError: If ``policy`` or ``k`` is invalid.
        """
        history = cls(policy, k)
        for record in sorted(records, key=lambda r: r.checkpoint_id):
            history.add(record.checkpoint_id, record.returns, record.env_step, record.stamp,
                        reevaluations=record.reevaluations)
        if last_id is not None:
            last_id = _check_id(last_id)
            if history._last_id is None or last_id > history._last_id:
                history._last_id = last_id
        return history

    # -- queries -----------------------------------------------------------------------------

    @property
    def policy(self) -> str:
        """The retention policy, ``'all'`` or ``'best_k'``."""
        return self._policy

    @property
    def k(self) -> Optional[int]:
        """How many checkpoints ``'best_k'`` keeps; None for ``'all'``."""
        return self._k

    @property
    def last_id(self) -> Optional[int]:
        """The highest checkpoint id ever added (held or evicted); None if none yet."""
        return self._last_id

    def __len__(self) -> int:
        return self._size

    def __contains__(self, checkpoint_id) -> bool:
        return checkpoint_id in self._records

    def __repr__(self) -> str:
        k = '' if self._k is None else f', k={self._k}'
        return f'History(policy={self._policy!r}{k}, ids={self.ids()})'

    def ids(self) -> List[int]:
        """Return the held checkpoint ids, ascending."""
        return [int(i) for i in self._ids[:self._size]]

    def get(self, checkpoint_id: int) -> Record:
        """
        Return the record of a held checkpoint.

        :raises KeyError: If the checkpoint is not held (never added, or evicted).
        """
        try:
            return self._records[checkpoint_id]
        except KeyError:
            seen = 'was evicted' if checkpoint_id in self._seen else 'was never added'
            raise KeyError(
                f'checkpoint {checkpoint_id!r} is not in the history ({seen}; '
                f'held: {self._describe_ids()})') from None

    def records(self) -> List[Record]:
        """Return the held records, in ascending id order."""
        return [self._records[i] for i in self.ids()]

    def best(self) -> Optional[Record]:
        """Return the held record with the highest mean return (ties: the newest), or None."""
        if self._size == 0:
            return None
        means = self._means[:self._size]
        # Rows are in ascending id order: the last of the maxima is the newest.
        row = self._size - 1 - int(np.argmax(means[::-1]))
        return self._records[int(self._ids[row])]

    def matrix(self) -> Tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """
        Return the held evaluations as arrays for :func:`ctrlz_ros.statistics.rho`.

        The arrays are read-only views of the history's buffers, valid until the next
        :meth:`add`; copy them to keep them longer.

        :return: ``(ids, previous, counts, means)``: ``(K,)`` int64 ids ascending, the
            ``(K, Mmax)`` float64 returns, each row sorted ascending (every test is
            order-invariant; sorted rows make the searches faster) and NaN-padded after
            ``counts[k]`` values, ``(K,)`` int64 counts and ``(K,)`` float64 mean returns.
            ``Mmax`` is the largest count held (0 when empty).
        """
        size = self._size
        width = int(self._counts[:size].max()) if size else 0
        return (_view(self._ids[:size]), _view(self._previous[:size, :width]),
                _view(self._counts[:size]), _view(self._means[:size]))

    def moments(self) -> Tuple[np.ndarray, np.ndarray]:
        """
        Return read-only views of the held means and sample variances, row-aligned with
        :meth:`matrix`; a variance is NaN for an evaluation of a single return.
        """
        return _view(self._means[:self._size]), _view(self._variances[:self._size])

    def pooled(self) -> Tuple[np.ndarray, np.ndarray]:
        """
        Return the held returns pooled, for :func:`ctrlz_ros.statistics.rho_mann_whitney_pooled`.

        :return: ``(values, rows)``: every held return sorted ascending, and the
            :meth:`matrix` row each belongs to. Read-only views, valid until the next
            :meth:`add`.
        """
        return _view(self._pooled_values), _view(self._pooled_rows)

    # -- changes -----------------------------------------------------------------------------

    def add(self, checkpoint_id: int, returns, env_step: Optional[int] = None,
            stamp: float = 0.0, *, reevaluations: int = 0) -> List[int]:
        """
        Add a checkpoint's evaluation.

        On any error nothing changes.

        :param checkpoint_id: The checkpoint's id: above every id ever added.
        :param returns: Its evaluation's episode returns, 1-D, finite.
        :param env_step: The trainer's environment step at the checkpoint, if known.
        :param stamp: When the evaluation was received, in seconds.
        :param reevaluations: Re-evaluations already pooled into ``returns`` (a reload).
        :return: The ids evicted by ``'best_k'`` (possibly ``[checkpoint_id]`` itself), else
            ``[]``.
        :raises TypeError: If ``checkpoint_id`` is not an integer.
        :raises DuplicateCheckpointError: If ``checkpoint_id`` was already added (even if since
            evicted).
        :raises OutOfOrderCheckpointError: If ``checkpoint_id`` is below the last id added.
        :raises HistoryError: If ``checkpoint_id`` is negative.
        :raises ctrlz_ros.statistics.ReturnsError: If the returns are invalid.
        """
        checkpoint_id = self.check_new(checkpoint_id)
        returns = validate_returns(returns)
        mean, variance = moments(returns)
        record = Record(checkpoint_id, returns, mean, env_step, stamp, reevaluations)

        # Everything is validated: from here on nothing can fail but memory.
        self._append_row(record, variance)
        self._records[checkpoint_id] = record
        self._seen.add(checkpoint_id)
        self._last_id = checkpoint_id
        if self._policy == 'best_k' and self._size > self._k:
            return [self._evict_worst()]
        return []

    def check_new(self, checkpoint_id) -> int:
        """
        Check that :meth:`add` would accept this id, changing nothing.

        :return: The id as an int.
        :raises DuplicateCheckpointError: If it was already added.
        :raises OutOfOrderCheckpointError: If it is below the last id added.
        """
        checkpoint_id = _check_id(checkpoint_id)
        if checkpoint_id in self._seen or checkpoint_id == self._last_id:
            raise DuplicateCheckpointError(
                f'checkpoint {checkpoint_id} was already added to the history')
        if self._last_id is not None and checkpoint_id < self._last_id:
            raise OutOfOrderCheckpointError(
                f'checkpoint {checkpoint_id} arrived after checkpoint {self._last_id}: ids must '
                'increase')
        return checkpoint_id

    def pool(self, checkpoint_id: int, returns) -> Record:
        """
        Pool a re-evaluation of a held checkpoint into its record: its returns become the
        earlier ones followed by these, and its mean and variance follow (the winner's-curse
        guard: a lucky first evaluation is diluted by a fresh one of the same policy).

        On any error nothing changes.

        :return: The new record (``best_k`` evicts nothing here: the count is unchanged; a
            lowered mean only makes the checkpoint the first to go later).
        :raises KeyError: If the checkpoint is not held.
        :raises ctrlz_ros.statistics.ReturnsError: If the returns are invalid.
        """
        old = self.get(checkpoint_id)
        combined = np.concatenate([old.returns, validate_returns(returns)])
        combined = validate_returns(combined)
        mean, variance = moments(combined)
        record = Record(old.checkpoint_id, combined, mean, old.env_step, old.stamp,
                        old.reevaluations + 1)
        row = int(np.searchsorted(self._ids[:self._size], old.checkpoint_id))
        count = combined.size
        if count > self._previous.shape[1]:
            self._grow_width(max(count, 2 * self._previous.shape[1]))
        sorted_returns = np.sort(combined)
        self._previous[row, :count] = sorted_returns
        self._previous[row, count:] = np.nan
        self._counts[row] = count
        self._means[row] = mean
        self._variances[row] = variance
        keep = self._pooled_rows != row
        values, rows = self._pooled_values[keep], self._pooled_rows[keep]
        where = np.searchsorted(values, sorted_returns, side='right')
        self._pooled_values = np.insert(values, where, sorted_returns)
        self._pooled_rows = np.insert(rows, where, row)
        self._records[old.checkpoint_id] = record
        return record

    def _append_row(self, record: Record, variance: float) -> None:
        count = record.returns.size
        if self._size == self._ids.size:
            self._grow_rows(2 * self._ids.size)
        if count > self._previous.shape[1]:
            self._grow_width(max(count, 2 * self._previous.shape[1]))
        row = self._size
        sorted_returns = np.sort(record.returns)
        self._ids[row] = record.checkpoint_id
        self._previous[row, :count] = sorted_returns
        self._previous[row, count:] = np.nan
        self._counts[row] = count
        self._means[row] = record.mean
        self._variances[row] = variance
        where = np.searchsorted(self._pooled_values, sorted_returns, side='right')
        self._pooled_values = np.insert(self._pooled_values, where, sorted_returns)
        self._pooled_rows = np.insert(self._pooled_rows, where, row)
        self._size += 1

    def _grow_rows(self, capacity: int) -> None:
        size = self._size

        def grown(array, fill):
            new = np.full((capacity,) + array.shape[1:], fill, dtype=array.dtype)
            new[:size] = array[:size]
            return new

        self._ids = grown(self._ids, 0)
        self._previous = grown(self._previous, np.nan)
        self._counts = grown(self._counts, 0)
        self._means = grown(self._means, 0.0)
        self._variances = grown(self._variances, 0.0)

    def _grow_width(self, width: int) -> None:
        new = np.full((self._previous.shape[0], width), np.nan)
        new[:, :self._previous.shape[1]] = self._previous
        self._previous = new

    def _evict_worst(self) -> int:
        size = self._size
        # The lowest mean; on equal means the oldest (lowest row) goes, keeping the newer.
        row = int(np.argmin(self._means[:size]))
        checkpoint_id = int(self._ids[row])
        # Close the gap so rows stay in ascending id order (numpy copes with the overlap).
        for array in (self._ids, self._previous, self._counts, self._means, self._variances):
            array[row:size - 1] = array[row + 1:size]
        self._previous[size - 1] = np.nan
        keep = self._pooled_rows != row
        self._pooled_values = self._pooled_values[keep]
        rows = self._pooled_rows[keep]
        rows[rows > row] -= 1
        self._pooled_rows = rows
        self._size -= 1
        del self._records[checkpoint_id]
        return checkpoint_id

    def _describe_ids(self) -> str:
        ids = self.ids()
        if len(ids) > 10:
            return f'{len(ids)} checkpoints, {ids[0]}..{ids[-1]}'
        return ', '.join(str(i) for i in ids) or 'none'


def _view(array: np.ndarray) -> np.ndarray:
    """Return a read-only view, so a caller cannot corrupt the history's buffers."""
    view = array.view()
    view.setflags(write=False)
    return view
