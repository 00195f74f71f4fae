"""The contract's records: plain dataclasses, validated on construction.

Each record maps one-to-one onto a standard ROS message (see :mod:`.convert`); they carry no
ROS types so that both nodes and their pure cores can use them.
"""

from dataclasses import dataclass, field
import math
import re
from typing import Optional, Tuple


class ContractError(ValueError):
    """A message or record that does not follow the ctrlz contract."""


#: The largest return magnitude accepted. Far above any real return, and low enough that
#: sums and squares of up to a million of them stay finite (2 * 1e150 squared is 4e300), so
#: no statistic can overflow to inf.
MAX_ABS_RETURN = 1e150
#: At most this many characters of any string that came from the network go into a log line.
MAX_LOGGED_CHARS = 200
#: A run id: what ``run/<id>`` and ``ctrlz.run_id`` may hold (the trainer's default is
#: ``<algo>-<env>-s<seed>-<hex>``). It names a store directory: no '/', and it cannot be
#: '.' or '..' since it starts with a letter or digit.
RUN_ID_PATTERN = r'[A-Za-z0-9][A-Za-z0-9_.:-]{0,127}'


def clip(text, limit: int = MAX_LOGGED_CHARS) -> str:
    """:return: ``text`` (from the network) cut to ``limit`` characters, marked when cut."""
    text = str(text)
    if len(text) <= limit:
        return text
    return f'{text[:limit]}...[{len(text) - limit} more chars]'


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
    #: The trainer run the checkpoint belongs to (``layout.dim[i].label == 'run/<id>'``);
    #: '' when the sender gives none. The supervisor keeps one history per run.
    run_id: str = ''

    def __post_init__(self):
        _check_id(self.checkpoint_id)
        _check_id(self.reevaluation, 'reevaluation')
        if not isinstance(self.run_id, str) or (
                self.run_id and not re.fullmatch(RUN_ID_PATTERN, self.run_id)):
            raise ContractError(f'bad run id {clip(self.run_id, 64)!r}: expected '
                                f'{RUN_ID_PATTERN}')
        try:
            returns = tuple(map(float, self.returns))
        except (TypeError, ValueError) as exc:
            raise ContractError(f'returns must be numbers: {exc}') from None
        if not returns:
            raise ContractError(f'evaluation of checkpoint {self.checkpoint_id} has no returns')
        # The common case in one pass of builtins (per evaluation: a burst is thousands per
        # second); the loop below only finds what is wrong, and where.
        if all(map(math.isfinite, returns)) and max(map(abs, returns)) <= MAX_ABS_RETURN:
            object.__setattr__(self, 'returns', returns)
            return
        for i, r in enumerate(returns):
            if not math.isfinite(r):
                raise ContractError(
                    f'evaluation of checkpoint {self.checkpoint_id} has a non-finite return '
                    f'{r} at index {i}')
            if abs(r) > MAX_ABS_RETURN:
                raise ContractError(
                    f'evaluation of checkpoint {self.checkpoint_id} has a return {r:.3g} at '
                    f'index {i}, beyond the bound {MAX_ABS_RETURN:g}')
        object.__setattr__(self, 'returns', returns)


@dataclass(frozen=True)
class RevertRequest:
    """
    Ask a trainer to restore a checkpoint (``<ns>/ctrlz/revert``).

    Carried as named parameters of rcl_interfaces/srv/SetParametersAtomically:
    ``checkpoint_id`` (integer, required), ``reason`` (string), ``rho`` (double),
    ``sha256`` (string, the checkpoint content hash, checked by the trainer when given; a
    trainer that does not hold the target fetches it by this hash) and ``run_id`` (string,
    the trainer run the request is for: a trainer refuses a request for another run).
    """

    checkpoint_id: int
    reason: str = ''
    rho: float = float('nan')
    sha256: str = ''
    #: The checkpoint whose evaluation led to the revert; -1 for a manual one. The trainer
    #: treats a repeat of a (target, trigger) it already accepted as done (idempotent).
    trigger_id: int = -1
    #: The trainer run the request is for ('' = whichever: a manual request).
    run_id: str = ''

    def __post_init__(self):
        _check_id(self.checkpoint_id)
        if not isinstance(self.run_id, str) or (
                self.run_id and not re.fullmatch(RUN_ID_PATTERN, self.run_id)):
            raise ContractError(f'bad run id {clip(self.run_id, 64)!r}: expected '
                                f'{RUN_ID_PATTERN}')
        if isinstance(self.trigger_id, bool) or not isinstance(self.trigger_id, int) \
                or self.trigger_id < -1:
            raise ContractError(f'trigger_id must be an integer >= -1, got {self.trigger_id!r}')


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


#: Decision fields as KeyValues and CSV columns, in order (see :class:`DecisionRecord`).
DECISION_FIELDS = ('stamp', 'namespace', 'run_id', 'checkpoint', 'returns', 'mean', 'revert',
                   'target', 'argmin', 'min_rho', 'compared', 'test', 'threshold', 'reason')
#: Bound on a decision's reason (it is composed by the supervisor, never taken from the wire).
MAX_DECISION_REASON = 400


@dataclass(frozen=True)
class DecisionRecord:
    """
    One decision of the supervisor: the continual-improvement test on one evaluation.

    Published on ``<ns>/ctrlz/decision`` as a ``diagnostic_msgs/DiagnosticStatus`` (``name``
    ``ctrlz decision: <ns>``, ``hardware_id`` the namespace, ``level`` OK to keep training,
    WARN to revert, ``message`` the reason; every field below is a KeyValue of the same name)
    and, with a store, appended to ``decisions.csv`` with these columns.
    """

    namespace: str
    checkpoint: int
    revert: bool
    #: The checkpoint to revert to; None unless ``revert``.
    target: Optional[int]
    #: The checkpoint of the minimum rho (also when not reverting); None if none compared.
    argmin: Optional[int]
    min_rho: Optional[float]
    compared: int
    test: str
    threshold: float
    #: Mean return of the evaluation, and how many returns it had.
    mean: float
    returns: int
    reason: str
    run_id: str = ''
    #: Wall-clock time of the decision (seconds since the epoch).
    stamp: float = 0.0
