"""
The history of checkpoints and their evaluation returns that Ctrl-Z tests against.

A :class:`History` keeps every checkpoint (retention ``'all'``, the paper's default) or only
the best ``k`` by mean return (retention ``'best_k'``, which the paper suggests where storage is
a concern). Besides the :class:`~ctrlz_ros.core.checkpoint_record.Record` of each checkpoint it
maintains, incrementally, the summaries a decision reads, so that no decision rebuilds them:

- every evaluation's returns, sorted, in one buffer (:meth:`History.values`), for Mann-Whitney;
- each evaluation's lowest and highest return (:meth:`History.bounds`), which settle the
  comparisons with evaluations that do not overlap the current one without reading them;
- per-checkpoint means and sample variances (:meth:`History.moments`).

Adding a checkpoint costs ``O(m log m)`` for its ``m`` returns (amortized: buffers grow by
doubling), whatever the history's length; ``best_k``'s eviction adds ``O(k)``.

Pure numpy and the standard library: no rclpy, no torch.
"""

from typing import Dict, Iterable, List, Optional, Set, Tuple

import numpy as np

from ctrlz_ros.core.checkpoint_record import (
    check_id, DuplicateCheckpointError, HistoryError, OutOfOrderCheckpointError, Record)
from ctrlz_ros.core.statistics import moments, moments_of_valid, validate_returns

__all__ = [
    'RETENTIONS',
    'POLICIES',
    'HistoryError',
    'DuplicateCheckpointError',
    'OutOfOrderCheckpointError',
    'Record',
    'History',
]

#: Retention rules accepted by :class:`History` (the supervisor's ``history`` parameter).
RETENTIONS = ('all', 'best_k')
#: The former name of :data:`RETENTIONS`.
POLICIES = RETENTIONS

_INITIAL_ROWS = 16
_INITIAL_VALUES = 256


class History:
    """
    The checkpoints Ctrl-Z compares the current evaluation against.

    Checkpoint ids must strictly increase over the life of the history, evicted ones included,
    so that a replayed or reordered message can never be mistaken for a new checkpoint.

    Retention rules:

    - ``'all'``: keep every checkpoint (the paper's default); with ``max_records``, at most that
      many: past it the lowest mean goes, as with ``'best_k'`` (ours: a bound on the cost of a
      decision and on the memory of a long run).
    - ``'best_k'``: keep the ``k`` checkpoints with the highest mean return. On equal means the
      newer checkpoint is kept (the older is evicted): the newer policy has had more training
      for the same performance. The checkpoint just added may itself be evicted, if it is
      strictly the worst.

    :param retention: One of :data:`RETENTIONS`.
    :param k: How many checkpoints ``'best_k'`` keeps, >= 1; must be None for ``'all'``.
    :param max_records: The bound of ``'all'`` (None: none); must be None for ``'best_k'``.
    :raises ValueError: If ``retention``, ``k`` or ``max_records`` is invalid.
    """

    def __init__(self, retention: str = 'all', k: Optional[int] = None, *,
                 max_records: Optional[int] = None):
        if retention not in RETENTIONS:
            raise ValueError(f'unknown retention {retention!r}: expected one of '
                             f'{", ".join(RETENTIONS)}')
        if retention == 'best_k':
            if isinstance(k, bool) or not isinstance(k, (int, np.integer)) or k < 1:
                raise ValueError(f"retention 'best_k' needs an integer k >= 1, got {k!r}")
            k = int(k)
        elif k is not None:
            raise ValueError(
                f"k applies only to retention 'best_k', got k={k!r} with {retention!r}")
        if max_records is not None:
            if retention != 'all' or isinstance(max_records, bool) or not isinstance(
                    max_records, (int, np.integer)) or max_records < 1:
                raise ValueError(f"max_records is an integer >= 1 for retention 'all', got "
                                 f'{max_records!r} with {retention!r}')
            max_records = int(max_records)
        self._retention = retention
        self._k = k
        self._max_records = max_records
        #: Records the bound of ``'all'`` has taken out (``max_records``).
        self.bounded_out = 0
        self._records: Dict[int, Record] = {}
        self._seen: Set[int] = set()
        self._last_id: Optional[int] = None
        # Row r of the arrays below is the r-th held checkpoint in ascending id order (ids only
        # ever increase, so adding appends). Pre-allocated, grown by doubling.
        self._size = 0
        self._ids = np.zeros(_INITIAL_ROWS, dtype=np.int64)
        self._counts = np.zeros(_INITIAL_ROWS, dtype=np.int64)
        self._starts = np.zeros(_INITIAL_ROWS, dtype=np.int64)
        self._means = np.zeros(_INITIAL_ROWS)
        self._variances = np.zeros(_INITIAL_ROWS)
        self._lows = np.zeros(_INITIAL_ROWS)
        self._highs = np.zeros(_INITIAL_ROWS)
        # Row r's sorted returns are _values[_starts[r]:_starts[r] + _counts[r]]. Pooling and
        # eviction leave holes, squeezed out once they outweigh the live values.
        self._values = np.zeros(_INITIAL_VALUES)
        self._end = 0
        self._live = 0

    @classmethod
    def from_records(cls, records: Iterable[Record], retention: str = 'all',
                     k: Optional[int] = None, *, last_id: Optional[int] = None,
                     max_records: Optional[int] = None) -> 'History':
        """
        Rebuild a history, e.g. from :meth:`ctrlz_ros.core.store.HistoryStore.load` after a restart.

        The records are added in ascending id order (the order given does not matter), with
        their means recomputed from their returns; ``'best_k'`` evicts as it goes (stored files
        of ids that are not in :meth:`ids` afterwards can be deleted).

        :param records: The records to add.
        :param retention: The retention rule, as for :class:`History`.
        :param k: As for :class:`History`.
        :param max_records: As for :class:`History`.
        :param last_id: The highest id the history had ever seen, if known (e.g. kept in the
            store's state), so that ids evicted before the restart stay rejected.
        :raises DuplicateCheckpointError: If two records share an id.
        :raises ValueError: If ``retention`` or ``k`` is invalid.
        """
        history = cls(retention, k, max_records=max_records)
        for record in sorted(records, key=lambda r: r.checkpoint_id):
            history.add(record.checkpoint_id, record.returns, record.env_step, record.stamp,
                        reevaluations=record.reevaluations)
        if last_id is not None:
            last_id = check_id(last_id)
            if history._last_id is None or last_id > history._last_id:
                history._last_id = last_id
        return history

    # -- queries -----------------------------------------------------------------------------

    @property
    def retention(self) -> str:
        """The retention rule, ``'all'`` or ``'best_k'``."""
        return self._retention

    @property
    def k(self) -> Optional[int]:
        """How many checkpoints ``'best_k'`` keeps; None for ``'all'``."""
        return self._k

    @property
    def max_records(self) -> Optional[int]:
        """The bound of ``'all'``; None for none (and for ``'best_k'``)."""
        return self._max_records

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
        return f'History(retention={self._retention!r}{k}, ids={self.ids()})'

    def ids(self) -> List[int]:
        """Return the held checkpoint ids, ascending."""
        return self._ids[:self._size].tolist()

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

    def summary(self) -> Tuple[np.ndarray, np.ndarray, np.ndarray]:
        """
        Return ``(ids, counts, means)``: ``(K,)`` int64 ids ascending, the number of returns of
        each and their means. Read-only views, valid until the next change.
        """
        size = self._size
        return _view(self._ids[:size]), _view(self._counts[:size]), _view(self._means[:size])

    def moments(self) -> Tuple[np.ndarray, np.ndarray]:
        """
        Return read-only views of the held means and sample variances, row-aligned with
        :meth:`summary`; a variance is NaN for an evaluation of a single return.
        """
        return _view(self._means[:self._size]), _view(self._variances[:self._size])

    def bounds(self) -> Tuple[np.ndarray, np.ndarray]:
        """Return read-only views of each held evaluation's lowest and highest return."""
        return _view(self._lows[:self._size]), _view(self._highs[:self._size])

    def values(self, rows=None) -> np.ndarray:
        """
        Return held evaluations' returns, each sorted ascending, one evaluation after another.

        :param rows: Row indices (ascending or not) or a slice of rows, into :meth:`summary`;
            None: every row.
        :return: ``(N,)`` float64, the returns of ``rows`` in that order (``counts[rows]`` of
            each); read-only, valid until the next change.
        """
        if rows is None:
            if self._end == self._live:  # no holes: the rows lie in order already
                return _view(self._values[:self._end])
            rows = slice(0, self._size)
        elif isinstance(rows, slice):
            first, stop, step = rows.indices(self._size)  # within the held rows
            if not range(first, stop, step):
                return _view(self._values[:0])
            if step == 1 and self._end == self._live:
                # No holes, a run of rows (a decision's overlapping ones, mostly): a slice of
                # the buffer, which holds the rows in order.
                return _view(self._values[self._starts[first]:
                                          self._starts[stop - 1] + self._counts[stop - 1]])
            rows = slice(first, stop, step)
        starts, counts = self._starts[rows], self._counts[rows]
        offsets = np.cumsum(counts) - counts
        index = np.arange(int(counts.sum())) + np.repeat(starts - offsets, counts)
        return _view(self._values[index])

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
        :return: The ids evicted by ``'best_k'`` or the bound of ``'all'`` (possibly
            ``[checkpoint_id]`` itself), else ``[]``.
        :raises TypeError: If ``checkpoint_id`` is not an integer.
        :raises DuplicateCheckpointError: If ``checkpoint_id`` was already added (even if since
            evicted).
        :raises OutOfOrderCheckpointError: If ``checkpoint_id`` is below the last id added.
        :raises HistoryError: If ``checkpoint_id`` is negative.
        :raises ctrlz_ros.core.statistics.ReturnsError: If the returns are invalid.
        """
        checkpoint_id = self.check_new(checkpoint_id)
        returns = validate_returns(returns)
        mean, variance = moments_of_valid(returns)
        record = Record.of_valid(checkpoint_id, returns, mean, env_step, stamp, reevaluations)

        # Everything is validated: from here on nothing can fail but memory.
        row = self._size
        if row == self._ids.size:
            self._grow_rows(2 * row)
        self._ids[row] = checkpoint_id
        self._set_row(row, record, variance)
        self._size += 1
        self._records[checkpoint_id] = record
        self._seen.add(checkpoint_id)
        self._last_id = checkpoint_id
        if self._retention == 'best_k' and self._size > self._k:
            return [self._evict_worst()]
        if self._max_records is not None and self._size > self._max_records:
            self.bounded_out += 1
            return [self._evict_worst()]
        return []

    def check_new(self, checkpoint_id) -> int:
        """
        Check that :meth:`add` would accept this id, changing nothing.

        :return: The id as an int.
        :raises DuplicateCheckpointError: If it was already added.
        :raises OutOfOrderCheckpointError: If it is below the last id added.
        """
        checkpoint_id = check_id(checkpoint_id)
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
        :raises ctrlz_ros.core.statistics.ReturnsError: If the returns are invalid.
        """
        old = self.get(checkpoint_id)
        combined = np.concatenate([old.returns, validate_returns(returns)])
        combined = validate_returns(combined)
        mean, variance = moments(combined)
        record = Record(old.checkpoint_id, combined, mean, old.env_step, old.stamp,
                        old.reevaluations + 1)
        row = int(np.searchsorted(self._ids[:self._size], old.checkpoint_id))
        self._set_row(row, record, variance, replaced=int(self._counts[row]))
        self._records[old.checkpoint_id] = record
        return record

    def retract_last(self, checkpoint_id: int, last_id: Optional[int]) -> None:
        """
        Take back the newest checkpoint as if it had never been added (a forged id far ahead of
        the stream, see :class:`~ctrlz_ros.core.supervision.Supervision`): its row goes, and ids
        continue above ``last_id``.
        """
        if checkpoint_id in self._records:
            row = self._size - 1  # ids ascend: the newest is the last row
            if int(self._ids[row]) != checkpoint_id:
                raise ValueError(f'checkpoint {checkpoint_id} is not the newest')
            count = int(self._counts[row])
            if int(self._starts[row]) + count == self._end:
                self._end -= count
            self._live -= count
            self._size -= 1
            del self._records[checkpoint_id]
        self._seen.discard(checkpoint_id)
        self._last_id = last_id

    def _set_row(self, row: int, record: Record, variance: float, replaced: int = 0) -> None:
        # A pooled row's old returns stay where they were, as a hole.
        count = record.returns.size
        start = self._reserve(count)
        block = self._values[start:start + count]
        block[:] = record.returns
        block.sort()
        self._end = start + count
        self._live += count - replaced
        self._starts[row] = start
        self._counts[row] = count
        self._means[row] = record.mean
        self._variances[row] = variance
        self._lows[row] = block[0]
        self._highs[row] = block[-1]

    def _reserve(self, count: int) -> int:
        """:return: Where ``count`` new values go, having made room (squeezing holes first)."""
        if self._end + count <= self._values.size:
            return self._end
        if self._end > 2 * self._live:
            self._squeeze()
        if self._end + count > self._values.size:
            grown = np.zeros(max(2 * self._values.size, self._end + count))
            grown[:self._end] = self._values[:self._end]
            self._values = grown
        return self._end

    def _squeeze(self) -> None:
        # Rewrite the live values in row order: O(N), at most once per N/2 values of holes.
        live = np.array(self.values())
        size = self._size
        self._values[:live.size] = live
        self._starts[:size] = np.cumsum(self._counts[:size]) - self._counts[:size]
        self._end = self._live = live.size

    def _grow_rows(self, capacity: int) -> None:
        size = self._size
        for name in ('_ids', '_counts', '_starts', '_means', '_variances', '_lows', '_highs'):
            old = getattr(self, name)
            new = np.zeros(capacity, dtype=old.dtype)
            new[:size] = old[:size]
            setattr(self, name, new)

    def _evict_worst(self) -> int:
        size = self._size
        # The lowest mean; on equal means the oldest (lowest row) goes, keeping the newer.
        row = int(np.argmin(self._means[:size]))
        checkpoint_id = int(self._ids[row])
        self._live -= int(self._counts[row])
        # Close the gap so rows stay in ascending id order (numpy copes with the overlap).
        for array in (self._ids, self._counts, self._starts, self._means, self._variances,
                      self._lows, self._highs):
            array[row:size - 1] = array[row + 1:size]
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
