"""
One checkpoint's evaluation as the supervisor holds it (:class:`Record`), the errors of a
checkpoint that cannot join a history, and :class:`Dropped`, a message the supervision refused.

Pure numpy and the standard library: no rclpy, no torch.
"""

from dataclasses import dataclass
from typing import Optional

import numpy as np

from ctrlz_ros.core.statistics import moments, validate_returns

__all__ = [
    'Dropped',
    'HistoryError',
    'DuplicateCheckpointError',
    'OutOfOrderCheckpointError',
    'Record',
    'check_id',
]


class Dropped(Exception):
    """A message that was refused; the message says why. Nothing stored was changed."""

    def __init__(self, message: str, *, replay: bool = False):
        super().__init__(message)
        #: True for an exact copy of something already held (a transient-local replay after a
        #: restart): worth a debug line, not a warning.
        self.replay = replay


class HistoryError(ValueError):
    """A checkpoint that cannot be added to the history."""


class DuplicateCheckpointError(HistoryError):
    """A checkpoint id that the history has already seen (held or evicted)."""


class OutOfOrderCheckpointError(HistoryError):
    """A checkpoint id lower than the highest one already seen."""


def check_id(checkpoint_id) -> int:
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
    :ivar mean: Their mean, as :func:`ctrlz_ros.core.statistics.moments` computes it.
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
        object.__setattr__(self, 'checkpoint_id', check_id(self.checkpoint_id))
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

        :raises ctrlz_ros.core.statistics.ReturnsError: If the returns are invalid.
        """
        returns = validate_returns(returns)
        return cls(checkpoint_id, returns, moments(returns)[0], env_step, stamp)

    @classmethod
    def of_valid(cls, checkpoint_id: int, returns: np.ndarray, mean: float,
                 env_step: Optional[int], stamp: float, reevaluations: int) -> 'Record':
        """
        A record of fields already checked, built without checking them again (the history's
        add, per evaluation): ``returns`` is a fresh array from
        :func:`~ctrlz_ros.core.statistics.validate_returns` (made read-only here), the id from
        :func:`check_id`.
        """
        returns.setflags(write=False)
        record = object.__new__(cls)
        for name, value in (('checkpoint_id', checkpoint_id), ('returns', returns),
                            ('mean', float(mean)),
                            ('env_step', None if env_step is None else int(env_step)),
                            ('stamp', float(stamp)), ('reevaluations', int(reevaluations))):
            object.__setattr__(record, name, value)
        return record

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
