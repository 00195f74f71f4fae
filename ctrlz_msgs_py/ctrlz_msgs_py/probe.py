"""The conformance kit's probe (:mod:`.testing`): everything a trainer publishes, and its revert.

:class:`TrainerProbe` subscribes to one trainer's evaluations, checkpoints and episode returns
on a node that something spins (:class:`~.spun.SpunContext`), and calls its revert service
with ``call_async``; :func:`wait` waits on a condition, auditing the checkpoints as it goes.
"""

import threading
import time
from typing import Callable, Dict, List, NamedTuple, Optional, Union

from std_msgs.msg import Float64, Float64MultiArray, UInt8MultiArray

from . import names
from .codec import Checkpoint, decode_checkpoint
from .convert import (
    checkpoint_from_msg, episode_return_from_msg, evaluation_from_msg, revert_request_to_srv,
    revert_result_from_srv,
)
from .polling import poll
from .qos import CHECKPOINT_QOS, EPISODE_RETURN_QOS, EVALUATION_QOS
from .records import ContractError, Evaluation, RevertRequest, RevertResult

DEFAULT_TIMEOUT = 120.0
#: Seconds an evaluation may arrive ahead of its checkpoint (published before it, on another
#: topic) before the kit calls it missing.
CHECKPOINT_GRACE_S = 5.0


class ConformanceFailure(AssertionError):
    """The trainer does not follow the ctrlz contract; the message says how."""


class Accepted(NamedTuple):
    """A revert :func:`check_revert_accepts_known_id` had accepted, and what the probe held."""

    checkpoint_id: int
    #: Evaluation and checkpoint messages held when the request was sent (evidence of the
    #: restore counts from here: a fast trainer may restore before its answer arrives) ...
    evaluations_asked: int
    checkpoints_asked: int
    #: ... and when the answer came (what came before was published before the trainer took
    #: the request: not the restore's delay).
    evaluations_answered: int
    checkpoints_answered: int


def wait(predicate: Callable, timeout: float, what: str, probe=None):
    def audited():
        if probe is not None:
            probe.audit_checkpoints()
        return predicate()
    value = poll(audited, timeout)
    if not value:
        raise ConformanceFailure(f'timed out after {timeout:g} s waiting for {what}')
    return value


class TrainerProbe:
    """
    Everything a trainer in ``namespace`` publishes, and a client of its revert service.

    :param node: An rclpy node that something spins (e.g. the ``ctrlz_probe`` fixture's).
    """

    def __init__(self, node, namespace: str, timeout: float = DEFAULT_TIMEOUT,
                 checkpoint_grace_s: Optional[float] = None):
        from rcl_interfaces.srv import SetParametersAtomically
        self.namespace = names.normalize_namespace(namespace)
        self.timeout = timeout
        #: See :data:`CHECKPOINT_GRACE_S` (at most half the timeout, so that it fires first).
        self.checkpoint_grace_s = checkpoint_grace_s if checkpoint_grace_s is not None else \
            min(CHECKPOINT_GRACE_S, timeout / 2)
        #: Set by :func:`check_checkpoints` (and :func:`check_trainer` with weights): from then
        #: on every wait of the kit also fails on evaluations whose checkpoints do not come.
        self.expect_weights = False
        self._lock = threading.Lock()
        #: Every evaluation message, in arrival order: an Evaluation or the ContractError.
        self.evaluations: List[Union[Evaluation, ContractError]] = []
        self._arrived: Dict[int, float] = {}  # first evaluation id -> monotonic arrival
        #: Every checkpoint message: ``(label id, Checkpoint)`` or the error.
        self.checkpoints: List[Union[tuple, ContractError]] = []
        self.episode_returns: List[float] = []
        node.create_subscription(Float64MultiArray, names.evaluation_topic(self.namespace),
                                 self._on_evaluation, EVALUATION_QOS)
        node.create_subscription(UInt8MultiArray, names.checkpoint_topic(self.namespace),
                                 self._on_checkpoint, CHECKPOINT_QOS)
        node.create_subscription(Float64, names.episode_return_topic(self.namespace),
                                 self._on_return, EPISODE_RETURN_QOS)
        self._client = node.create_client(SetParametersAtomically,
                                          names.revert_service(self.namespace))
        #: The last revert :func:`check_revert_accepts_known_id` had accepted, for
        #: :func:`check_revert_restores`.
        self.accepted: Optional[Accepted] = None

    def _on_evaluation(self, msg):
        try:
            record = evaluation_from_msg(msg)
        except ContractError as exc:
            record = exc
        with self._lock:
            self.evaluations.append(record)
            if isinstance(record, Evaluation) and not record.reevaluation:
                self._arrived.setdefault(record.checkpoint_id, time.monotonic())

    def _on_checkpoint(self, msg):
        try:
            label_id, blob = checkpoint_from_msg(msg)
            entry = (label_id, decode_checkpoint(blob))
        except ContractError as exc:  # CheckpointError is one
            entry = exc
        with self._lock:
            self.checkpoints.append(entry)

    def _on_return(self, msg):
        with self._lock:
            self.episode_returns.append(episode_return_from_msg(msg).value)

    def snapshot(self):
        """:return: Copies of (evaluations, checkpoints)."""
        with self._lock:
            return list(self.evaluations), list(self.checkpoints)

    def revert(self, checkpoint_id: int, sha256: str = '',
               reason: str = 'ctrlz conformance check') -> RevertResult:
        """Call the revert service and return the trainer's answer."""
        wait(self._client.service_is_ready, self.timeout,
              f'the revert service {names.revert_service(self.namespace)}')
        future = self._client.call_async(
            revert_request_to_srv(RevertRequest(checkpoint_id, reason, float('nan'), sha256)))
        wait(future.done, self.timeout, f'an answer to a revert to {checkpoint_id}')
        return revert_result_from_srv(future.result())

    def first_evaluations(self) -> List[Evaluation]:
        return [e for e in self.snapshot()[0] if isinstance(e, Evaluation) and not e.reevaluation]

    def known_checkpoints(self) -> Dict[int, Checkpoint]:
        return dict(e for e in self.snapshot()[1] if not isinstance(e, ContractError))

    def missing_checkpoints(self, overdue: bool = True) -> List[int]:
        """
        :param overdue: Only those whose evaluation came more than ``checkpoint_grace_s`` ago.
        :return: Ids of evaluations without their checkpoint, from the oldest checkpoint held
            on (a probe that joins late gets the last 4096 evaluations but only 4 checkpoints).
        """
        held = self.known_checkpoints()
        low = min(held) if held else None
        with self._lock:
            arrived = dict(self._arrived)
        now = time.monotonic()
        return sorted(i for i, at in arrived.items() if i not in held and (
            low is None or i >= low) and (not overdue or now - at > self.checkpoint_grace_s))

    def audit_checkpoints(self) -> None:
        """
        :raises ConformanceFailure: If weights are expected and evaluations go without their
            checkpoints: none at all within the grace of the first evaluation, or ids never
            checkpointed. Two missing and a third of the evaluations at least: KEEP_LAST 4
            may drop one checkpoint under a lagging reader, as DDS does to the supervisor.
        """
        if not self.expect_weights:
            return
        missing = self.missing_checkpoints()
        if not missing:
            return
        held = sorted(self.known_checkpoints())
        ns, topic = self.namespace or '/', names.checkpoint_topic(self.namespace)
        grace = f'{self.checkpoint_grace_s:g} s'
        if not held:
            raise ConformanceFailure(
                f'{ns}: no checkpoint on {topic} within {grace} of evaluation {missing[0]} '
                f'({len(missing)} evaluation(s) without one): each evaluation\'s checkpoint '
                'goes first (check_trainer(weights=False) for a trainer that keeps its weights '
                'to itself)')
        with self._lock:
            judged = [i for i, at in self._arrived.items() if i >= held[0]
                      and time.monotonic() - at > self.checkpoint_grace_s]
        if len(missing) >= 2 and 3 * len(missing) >= len(judged):
            raise ConformanceFailure(
                f'{ns}: evaluations {missing[:8]} came with no checkpoint of their id on '
                f'{topic} (checkpoints held: {held[-8:]}): evaluations for ids never '
                'checkpointed')
