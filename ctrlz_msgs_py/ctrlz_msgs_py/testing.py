"""A conformance kit: pytest checks that a trainer node, in any language, speaks the contract.

Start your trainer (as its own process) in a ROS domain, point a :class:`TrainerProbe` at its
namespace, and run the checks; each raises :class:`ConformanceFailure` (an AssertionError)
that says what the trainer did wrong::

    # conftest.py
    pytest_plugins = ['ctrlz_msgs_py.testing']

    # test_my_trainer.py
    from ctrlz_msgs_py import testing

    def test_my_trainer_speaks_ctrlz(ctrlz_probe):       # ROS_DOMAIN_ID from the environment
        proc = subprocess.Popen(['my_trainer', '--ros-args', '-r', '__ns:=/robot1'])
        try:
            testing.check_trainer(ctrlz_probe('/robot1'))
        finally:
            proc.send_signal(signal.SIGINT); proc.wait(30)

The checks, one function each (:func:`check_trainer` runs them in order):

- :func:`check_evaluations`: evaluations arrive with ``checkpoint/<id>`` labels, finite returns,
  and ids that strictly increase (re-evaluations, ``reevaluation/<n>``, aside);
- :func:`check_checkpoints`: checkpoints decode, verify (content sha256) and carry their
  label's id, and every evaluation has its checkpoint, there within a few seconds of it (skip
  it for a trainer that keeps its weights to itself: weights are optional);
- :func:`check_revert_refuses_unknown_id` and :func:`check_revert_refuses_wrong_sha256`: both
  refused, with a reason;
- :func:`check_revert_accepts_known_id`: an earlier checkpoint (the one before the newest),
  with its sha256, accepted;
- :func:`check_revert_restores`: after that, the trainer shows the restore: its next
  checkpoint derives from the restored one (metadata ``derived_from``), or it evaluates the
  restored checkpoint again (a ``reevaluation/<n>`` of it, as many whole episodes as its first
  evaluation), or both, and then both must agree. The phase in progress when the revert
  arrived may publish its own evaluation first, nothing more. A trainer that shows neither
  cannot show a restore through the contract (``restore=False``: what it does show is still
  checked, so an ignored revert fails wherever checkpoints carry ``derived_from``).
"""

import os
import threading
import time
from typing import Callable, Dict, List, NamedTuple, Optional, Union

from std_msgs.msg import Float64, Float64MultiArray, UInt8MultiArray

from . import names
from .codec import Checkpoint, decode_checkpoint
from .listening import DiagnosticsListener  # noqa: F401 (part of the kit)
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


def _wait(predicate: Callable, timeout: float, what: str, probe=None):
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
        _wait(self._client.service_is_ready, self.timeout,
              f'the revert service {names.revert_service(self.namespace)}')
        future = self._client.call_async(
            revert_request_to_srv(RevertRequest(checkpoint_id, reason, float('nan'), sha256)))
        _wait(future.done, self.timeout, f'an answer to a revert to {checkpoint_id}')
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


def check_evaluations(probe: TrainerProbe, count: int = 2,
                      timeout: Optional[float] = None) -> List[Evaluation]:
    """Wait for ``count`` evaluations; every one valid, ids strictly increasing."""
    def enough():
        evaluations = probe.snapshot()[0]
        bad = [e for e in evaluations if isinstance(e, ContractError)]
        if bad:
            raise ConformanceFailure(f'{probe.namespace or "/"}: invalid evaluation: {bad[0]}')
        return len([e for e in evaluations if not e.reevaluation]) >= count

    _wait(enough, timeout or probe.timeout, f'{count} evaluations on '
          f'{names.evaluation_topic(probe.namespace)}', probe)
    firsts = probe.first_evaluations()
    ids = [e.checkpoint_id for e in firsts]
    for before, after in zip(ids, ids[1:]):
        if after <= before:
            raise ConformanceFailure(
                f'{probe.namespace or "/"}: evaluation ids must strictly increase, got {ids}')
    return firsts


def check_checkpoints(probe: TrainerProbe, count: int = 2,
                      timeout: Optional[float] = None) -> Dict[int, Checkpoint]:
    """
    Wait for ``count`` checkpoints; every one decodes, verifies and matches its label, and
    every evaluation seen has its checkpoint (from then on the probe's later waits check that
    too: :meth:`TrainerProbe.audit_checkpoints`).
    """
    probe.expect_weights = True

    def enough():
        entries = probe.snapshot()[1]
        bad = [e for e in entries if isinstance(e, ContractError)]
        if bad:
            raise ConformanceFailure(f'{probe.namespace or "/"}: invalid checkpoint: {bad[0]}')
        # Those still within the grace are waited for (an evaluation may overtake its
        # checkpoint); the audit judges those past it.
        waiting = set(probe.missing_checkpoints(overdue=False)) - set(
            probe.missing_checkpoints())
        return len(entries) >= count and not waiting

    _wait(enough, timeout or probe.timeout, f'{count} checkpoints on '
          f'{names.checkpoint_topic(probe.namespace)}', probe)
    entries = probe.snapshot()[1]
    for label_id, checkpoint in entries:
        if checkpoint.meta.checkpoint_id != label_id:
            raise ConformanceFailure(
                f'{probe.namespace or "/"}: checkpoint labelled {label_id} carries '
                f'ctrlz.checkpoint_id {checkpoint.meta.checkpoint_id}')
    ids = [label_id for label_id, _ in entries]
    if any(after <= before for before, after in zip(ids, ids[1:])):
        raise ConformanceFailure(f'{probe.namespace or "/"}: checkpoint ids must strictly '
                                 f'increase, got {ids}')
    return dict(entries)


def _refused(probe, result: RevertResult, what: str):
    if result.successful:
        raise ConformanceFailure(f'{probe.namespace or "/"}: a revert to {what} was accepted; '
                                 'it must be refused')
    if not result.reason.strip():
        raise ConformanceFailure(f'{probe.namespace or "/"}: a revert to {what} was refused '
                                 'without a reason')
    return result


def check_revert_refuses_unknown_id(probe: TrainerProbe) -> RevertResult:
    """A revert to an id the trainer never published is refused, with a reason."""
    ids = [e.checkpoint_id for e in probe.first_evaluations()]
    unknown = (max(ids) if ids else 0) + 1_000_000
    return _refused(probe, probe.revert(unknown), f'the unknown checkpoint {unknown}')


def _newest(probe):
    firsts = probe.first_evaluations()
    if not firsts:
        raise ConformanceFailure('run check_evaluations first: no evaluation seen')
    return firsts[-1].checkpoint_id


def check_revert_refuses_wrong_sha256(probe: TrainerProbe) -> RevertResult:
    """A revert to a known id with a wrong sha256 is refused, with a reason."""
    target = _newest(probe)
    known = probe.known_checkpoints().get(target)
    right = known.meta.sha256 if known is not None else ''
    wrong = ('0' if right[:1] != '0' else '1') + right[1:] if right else 'f' * 64
    return _refused(probe, probe.revert(target, wrong),
                    f'checkpoint {target} with a wrong sha256')


def _earlier(probe):
    # The newest checkpoint is the one the policy derives from already: a trainer that did
    # nothing would look restored. The one before it is held by any trainer that keeps more
    # than one revert target, and its natural successor has arrived already.
    held = sorted(probe.known_checkpoints())
    if len(held) >= 2:
        return held[-2]
    ids = [e.checkpoint_id for e in probe.first_evaluations()]
    return ids[-2] if len(ids) >= 2 else _newest(probe)


def check_revert_accepts_known_id(probe: TrainerProbe) -> int:
    """
    A revert to an earlier checkpoint (the one before the newest, with its sha256 when seen)
    is accepted; its id.
    """
    target = _earlier(probe)
    known = probe.known_checkpoints().get(target)
    asked = [len(x) for x in probe.snapshot()]
    result = probe.revert(target, known.meta.sha256 if known is not None else '')
    if not result.successful:
        raise ConformanceFailure(f'{probe.namespace or "/"}: a revert to the known checkpoint '
                                 f'{target} was refused: {result.reason!r}')
    probe.accepted = Accepted(target, *asked, *[len(x) for x in probe.snapshot()])
    return target


def _derived_from(checkpoint: Checkpoint) -> Optional[str]:
    return checkpoint.meta.extra.get('derived_from')


def check_revert_restores(probe: TrainerProbe, timeout: Optional[float] = None, *,
                          required: bool = True) -> Union[Evaluation, Checkpoint, None]:
    """
    After the revert :func:`check_revert_accepts_known_id` had accepted, the trainer shows
    that it restored the checkpoint, with at most the phase in progress published before:

    - where its checkpoints carry ``derived_from`` (the checkpoint the evaluated policy derives
      from, as ``TrainerLink`` and our trainer write it), a new checkpoint derives from the
      restored one, at most one other new checkpoint before it; two new checkpoints from
      elsewhere fail, whatever else the trainer published (a re-evaluation included);
    - where it re-evaluates, the re-evaluation (``reevaluation/<n>``) has as many whole
      episodes as the checkpoint's first evaluation, at most one new evaluation before it.

    :param required: Fail a trainer that shows neither (no ``derived_from``, no
        re-evaluation); False: return None for it, what it does show is still checked.
    :return: The re-evaluation if one came, else the checkpoint derived from the restored one
        (None where nothing could show it and ``required`` is False).
    """
    if probe.accepted is None:
        raise ConformanceFailure('run check_revert_accepts_known_id first: no accepted revert')
    accepted = probe.accepted
    target, ns = accepted.checkpoint_id, probe.namespace or '/'
    first = {e.checkpoint_id: e for e in probe.first_evaluations()}.get(target)
    found = {}

    def new_evaluations(evaluations, end=None):
        return [x for x in evaluations[accepted.evaluations_answered:end]
                if isinstance(x, Evaluation) and not x.reevaluation]

    def reevaluated(evaluations):
        # From the request on: a fast trainer may restore before its answer arrives.
        for i in range(accepted.evaluations_asked, len(evaluations)):
            e = evaluations[i]
            if isinstance(e, Evaluation) and e.reevaluation and e.checkpoint_id == target:
                others = new_evaluations(evaluations, i)
                if len(others) > 1:
                    raise ConformanceFailure(
                        f'{ns}: {len(others)} new evaluations came before the re-evaluation '
                        f'of the restored checkpoint {target}: the restore waited more than '
                        'the phase in progress')
                return e
        return None

    def derived(checkpoints):
        for i in range(accepted.checkpoints_asked, len(checkpoints)):
            entry = checkpoints[i]
            if isinstance(entry, ContractError) or _derived_from(entry[1]) != str(target):
                continue
            others = checkpoints[accepted.checkpoints_answered:i]
            if len(others) > 1:
                raise ConformanceFailure(
                    f'{ns}: {len(others)} new checkpoints came before the first derived from '
                    f'the restored checkpoint {target}: the restore waited more than the phase '
                    'in progress')
            return entry[1]
        since = [e for e in checkpoints[accepted.checkpoints_answered:]
                 if not isinstance(e, ContractError)]
        if len(since) >= 2:
            sources = sorted({_derived_from(c) or '?' for _, c in since})
            fake = (f'; its re-evaluation of {target} notwithstanding, nothing was restored'
                    if found.get('reevaluation') is not None else '')
            raise ConformanceFailure(
                f'{ns}: the revert to checkpoint {target} was accepted, but the checkpoints '
                f'published since ({[i for i, _ in since]}) derive from {", ".join(sources)}, '
                f'not from {target}: it was not restored{fake}')
        return None

    def shown():
        evaluations, checkpoints = probe.snapshot()
        found['reevaluation'] = found.get('reevaluation') or reevaluated(evaluations)
        lineage = any(not isinstance(e, ContractError) and _derived_from(e[1]) is not None
                      for e in checkpoints)
        if lineage:
            found['checkpoint'] = derived(checkpoints)
            return found['checkpoint'] is not None
        if found['reevaluation'] is not None:
            return True
        if not required:
            return True  # nothing on the contract can show this trainer's restore
        if len(new_evaluations(evaluations)) > 1:
            raise ConformanceFailure(
                f'{ns}: no re-evaluation of the restored checkpoint {target} before two new '
                'evaluations, and no checkpoint of it carries derived_from: it was not '
                'restored, or it shows a restore neither way (check_trainer(restore=False))')
        return False

    _wait(shown, timeout or probe.timeout,
          f'a re-evaluation of the restored checkpoint {target} or a checkpoint derived from it',
          probe)
    reevaluation = found.get('reevaluation')
    if reevaluation is not None and first is not None and \
            len(reevaluation.returns) != len(first.returns):
        raise ConformanceFailure(
            f'{ns}: the re-evaluation of checkpoint {target} has '
            f'{len(reevaluation.returns)} returns, its evaluation {len(first.returns)}: '
            'episodes cut or missing')
    return reevaluation if reevaluation is not None else found.get('checkpoint')


def check_trainer(probe: TrainerProbe, *, weights: bool = True, restore: bool = True) -> None:
    """
    Every check in order. ``weights=False`` skips those that need checkpoints (a trainer
    that keeps its weights to itself); ``restore=False`` passes a trainer that cannot show a
    restore on the contract (:func:`check_revert_restores` with ``required=False``).
    """
    # From the first evaluation on: a trainer that sends no checkpoints fails within the
    # grace, not after the whole timeout.
    probe.expect_weights = weights
    check_evaluations(probe)
    if weights:
        check_checkpoints(probe)
    check_revert_refuses_unknown_id(probe)
    check_revert_refuses_wrong_sha256(probe)
    check_revert_accepts_known_id(probe)
    check_revert_restores(probe, required=restore)


class SpunContext:
    """
    An rclpy Context of its own in one ROS domain, its executor spun in a background thread
    (so that probes and tests can wait in the foreground); the nodes made by :meth:`node` are
    spun with it and destroyed by :meth:`close`. A context manager.

    :param domain_id: The ROS domain.
    :param events: Spin with rclpy's EventsExecutor (as the supervisor does: each callback as
        its event comes, no wait set rebuilt per wake over every entity) instead of the
        SingleThreadedExecutor. For many entities (benchmarks with hundreds of trainers).
    """

    def __init__(self, domain_id: int, events: bool = False):
        import rclpy
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.experimental import EventsExecutor
        self.domain_id = domain_id
        self.context = rclpy.Context()
        rclpy.init(context=self.context, domain_id=domain_id)
        self.executor = (EventsExecutor if events else SingleThreadedExecutor)(
            context=self.context)
        self.nodes = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._spin, daemon=True)
        self._thread.start()

    def _spin(self):
        from rclpy._rclpy_pybind11 import InvalidHandle
        while not self._stop.is_set() and self.context.ok():
            try:
                self.executor.spin_once(timeout_sec=0.05)
            except InvalidHandle:
                # An entity destroyed from another thread (a TrainerLink closed on one of these
                # nodes) while this one built its wait set: the next turn waits without it.
                # Uncaught, it ended this thread and nothing in the context was spun again.
                continue

    def node(self, name: str, namespace: str = ''):
        """:return: A new node in this context, spun from now on."""
        from rclpy.node import Node
        node = Node(name, namespace=namespace, context=self.context)
        self.nodes.append(node)
        self.executor.add_node(node)
        return node

    def close(self) -> None:
        """Stop spinning, destroy the nodes, shut the context down."""
        import rclpy
        self._stop.set()
        self._thread.join(5)
        for node in self.nodes:
            self.executor.remove_node(node)
            node.destroy_node()
        self.executor.shutdown()
        rclpy.try_shutdown(context=self.context)

    def __enter__(self) -> 'SpunContext':
        return self

    def __exit__(self, *exc) -> None:
        self.close()


# -- pytest fixtures (``pytest_plugins = ['ctrlz_msgs_py.testing']``) --------------------------

try:
    import pytest
except ImportError:  # the checks work without pytest; only the fixtures need it
    pytest = None

if pytest is not None:
    @pytest.fixture
    def ctrlz_domain_id() -> int:
        """The ROS domain of the trainer under test; override it to choose another."""
        return int(os.environ.get('ROS_DOMAIN_ID', '0'))

    @pytest.fixture
    def ctrlz_probe(ctrlz_domain_id):
        """A factory ``ctrlz_probe(namespace)`` of probes on a node spun in the background."""
        with SpunContext(ctrlz_domain_id) as ros:
            node = ros.node('ctrlz_conformance_probe')
            yield lambda namespace, timeout=DEFAULT_TIMEOUT: TrainerProbe(node, namespace, timeout)
