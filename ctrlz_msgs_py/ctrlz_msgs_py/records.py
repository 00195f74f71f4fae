"""The contract's records: plain dataclasses, validated on construction.

Each record maps one-to-one onto a standard ROS message (see :mod:`.convert`); they carry no
ROS types so that both nodes and their pure cores can use them.
"""

from dataclasses import dataclass, field
import math
from typing import Optional, Tuple


class ContractError(ValueError):
    """A message or record that does not follow the ctrlz contract."""


def _check_id(checkpoint_id, what='checkpoint_id') -> int:
    # bool is an int subclass; a True id is a bug upstream, not id 1.
    if isinstance(checkpoint_id, bool) or not isinstance(checkpoint_id, int):
        raise ContractError(f'{what} must be an integer, got {checkpoint_id!r}')
    if checkpoint_id < 0:
        raise ContractError(f'{what} must be >= 0, got {checkpoint_id}')
    return checkpoint_id


@dataclass(frozen=True)
class EpisodeReturn:
    """One finished episode's return (``<ns>/ctrlz/episode_return``, std_msgs/Float64)."""

    value: float


@dataclass(frozen=True)
class Evaluation:
    """
    The M returns of one evaluation of a frozen policy.

    Carried by ``<ns>/ctrlz/evaluation`` (std_msgs/Float64MultiArray) with
    ``layout.dim[0].label == 'checkpoint/<checkpoint_id>'``.
    """

    #: Id of the checkpoint (the frozen policy) that was evaluated; ids strictly increase.
    checkpoint_id: int
    #: The evaluation episodes' returns, in the order they were run.
    returns: Tuple[float, ...]
    #: 0 for the evaluation that comes with a new checkpoint; n >= 1 for the n-th
    #: re-evaluation of an earlier checkpoint after a revert to it (``layout.dim[1].label ==
    #: 'reevaluation/<n>'``), whose returns the supervisor pools into that checkpoint's record.
    reevaluation: int = 0

    def __post_init__(self):
        _check_id(self.checkpoint_id)
        _check_id(self.reevaluation, 'reevaluation')
        try:
            returns = tuple(float(r) for r in self.returns)
        except (TypeError, ValueError) as exc:
            raise ContractError(f'returns must be numbers: {exc}') from None
        if not returns:
            raise ContractError(f'evaluation of checkpoint {self.checkpoint_id} has no returns')
        for i, r in enumerate(returns):
            if not math.isfinite(r):
                raise ContractError(
                    f'evaluation of checkpoint {self.checkpoint_id} has a non-finite return '
                    f'{r} at index {i}')
        object.__setattr__(self, 'returns', returns)


@dataclass(frozen=True)
class RevertRequest:
    """
    Ask a trainer to restore a checkpoint (``<ns>/ctrlz/revert``).

    Carried as named parameters of rcl_interfaces/srv/SetParametersAtomically:
    ``checkpoint_id`` (integer, required), ``reason`` (string), ``rho`` (double) and
    ``sha256`` (string, the checkpoint content hash, checked by the trainer when given).
    """

    checkpoint_id: int
    reason: str = ''
    rho: float = float('nan')
    sha256: str = ''

    def __post_init__(self):
        _check_id(self.checkpoint_id)


@dataclass(frozen=True)
class RevertResult:
    """A trainer's answer to a :class:`RevertRequest` (``result.successful``, ``result.reason``)."""

    successful: bool
    reason: str = ''


#: diagnostic_msgs/DiagnosticStatus levels, without importing ROS here.
LEVEL_OK, LEVEL_WARN, LEVEL_ERROR, LEVEL_STALE = 0, 1, 2, 3


@dataclass(frozen=True)
class SupervisorStatus:
    """
    One supervised trainer's state, published as a DiagnosticStatus on ``/diagnostics``.

    ``name`` is ``ctrlz supervisor: <namespace>``, ``hardware_id`` the namespace, and every
    field below is a KeyValue of the same name.
    """

    namespace: str
    level: int = LEVEL_OK
    message: str = ''
    checkpoints: int = 0
    evaluations: int = 0
    reverts: int = 0
    failed_reverts: int = 0
    best_checkpoint: Optional[int] = None
    last_checkpoint: Optional[int] = None
    last_min_rho: Optional[float] = None
    last_revert_target: Optional[int] = None
    dropped_messages: int = 0
    test: str = ''
    threshold: float = float('nan')
    extra: Tuple[Tuple[str, str], ...] = field(default_factory=tuple)
