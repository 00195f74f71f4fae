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
  label's id (skip it for a trainer that keeps its weights to itself: weights are optional);
- :func:`check_revert_refuses_unknown_id` and :func:`check_revert_refuses_wrong_sha256`: both
  refused, with a reason;
- :func:`check_revert_accepts_known_id`: the newest checkpoint, with its sha256, accepted;
- :func:`check_revert_restores`: after that, the trainer evaluates the restored checkpoint
  again (a ``reevaluation/<n>`` of it, as many whole episodes as its first evaluation): it
  restored the checkpoint and evaluated it between episodes. The phase in progress when the
  revert arrived may publish its own evaluation first, nothing more. A trainer that does not
  re-evaluate reverted checkpoints cannot show a restore through the contract; skip it there.
"""

import os
import threading
from typing import Callable, Dict, List, Optional, Union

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


class ConformanceFailure(AssertionError):
    """The trainer does not follow the ctrlz contract; the message says how."""


def _wait(predicate: Callable, timeout: float, what: str):
    value = poll(predicate, timeout)
    if not value:
        raise ConformanceFailure(f'timed out after {timeout:g} s waiting for {what}')
    return value


class TrainerProbe:
    """
    Everything a trainer in ``namespace`` publishes, and a client of its revert service.

    :param node: An rclpy node that something spins (e.g. the ``ctrlz_probe`` fixture's).
    """

    def __init__(self, node, namespace: str, timeout: float = DEFAULT_TIMEOUT):
        from rcl_interfaces.srv import SetParametersAtomically
        self.namespace = names.normalize_namespace(namespace)
        self.timeout = timeout
        self._lock = threading.Lock()
        #: Every evaluation message, in arrival order: an Evaluation or the ContractError.
        self.evaluations: List[Union[Evaluation, ContractError]] = []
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
        #: ``(checkpoint id, evaluation messages seen when it was asked)`` of the last revert
        #: :func:`check_revert_accepts_known_id` had accepted, for :func:`check_revert_restores`.
        self.accepted: Optional[tuple] = None

    def _on_evaluation(self, msg):
        try:
            record = evaluation_from_msg(msg)
        except ContractError as exc:
            record = exc
        with self._lock:
            self.evaluations.append(record)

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
          f'{names.evaluation_topic(probe.namespace)}')
    firsts = probe.first_evaluations()
    ids = [e.checkpoint_id for e in firsts]
    for before, after in zip(ids, ids[1:]):
        if after <= before:
            raise ConformanceFailure(
                f'{probe.namespace or "/"}: evaluation ids must strictly increase, got {ids}')
    return firsts


def check_checkpoints(probe: TrainerProbe, count: int = 2,
                      timeout: Optional[float] = None) -> Dict[int, Checkpoint]:
    """Wait for ``count`` checkpoints; every one decodes, verifies and matches its label."""
    def enough():
        entries = probe.snapshot()[1]
        bad = [e for e in entries if isinstance(e, ContractError)]
        if bad:
            raise ConformanceFailure(f'{probe.namespace or "/"}: invalid checkpoint: {bad[0]}')
        return len(entries) >= count

    _wait(enough, timeout or probe.timeout, f'{count} checkpoints on '
          f'{names.checkpoint_topic(probe.namespace)}')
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


def check_revert_accepts_known_id(probe: TrainerProbe) -> int:
    """A revert to the newest checkpoint (with its sha256 when seen) is accepted; its id."""
    target = _newest(probe)
    known = probe.known_checkpoints().get(target)
    since = len(probe.snapshot()[0])
    result = probe.revert(target, known.meta.sha256 if known is not None else '')
    if not result.successful:
        raise ConformanceFailure(f'{probe.namespace or "/"}: a revert to the known checkpoint '
                                 f'{target} was refused: {result.reason!r}')
    probe.accepted = (target, since)
    return target


def check_revert_restores(probe: TrainerProbe, timeout: Optional[float] = None) -> Evaluation:
    """
    After the revert :func:`check_revert_accepts_known_id` had accepted, the trainer
    re-evaluates the checkpoint over as many whole episodes as its first evaluation, with at
    most one other evaluation (the phase in progress) before.
    """
    if probe.accepted is None:
        raise ConformanceFailure('run check_revert_accepts_known_id first: no accepted revert')
    checkpoint_id, since = probe.accepted
    first = {e.checkpoint_id: e for e in probe.first_evaluations()}.get(checkpoint_id)

    def arrived():
        later = probe.snapshot()[0][since:]
        for i, e in enumerate(later):
            if isinstance(e, Evaluation) and e.reevaluation and e.checkpoint_id == checkpoint_id:
                others = [x for x in later[:i] if not getattr(x, 'reevaluation', 0)]
                if len(others) > 1:
                    raise ConformanceFailure(
                        f'{probe.namespace or "/"}: {len(others)} new evaluations came before '
                        f'the re-evaluation of the restored checkpoint {checkpoint_id}: the '
                        'restore waited more than the phase in progress')
                return e
        if len([x for x in later if not getattr(x, 'reevaluation', 0)]) > 1:
            raise ConformanceFailure(
                f'{probe.namespace or "/"}: no re-evaluation of the restored checkpoint '
                f'{checkpoint_id} before two new evaluations: it was not restored')
        return None

    reevaluation = _wait(arrived, timeout or probe.timeout,
                         f'a re-evaluation of the restored checkpoint {checkpoint_id}')
    if first is not None and len(reevaluation.returns) != len(first.returns):
        raise ConformanceFailure(
            f'{probe.namespace or "/"}: the re-evaluation of checkpoint {checkpoint_id} has '
            f'{len(reevaluation.returns)} returns, its evaluation {len(first.returns)}: '
            'episodes cut or missing')
    return reevaluation


def check_trainer(probe: TrainerProbe, *, weights: bool = True, restore: bool = True) -> None:
    """Every check in order (``weights``/``restore`` False skip those that need them)."""
    check_evaluations(probe)
    if weights:
        check_checkpoints(probe)
    check_revert_refuses_unknown_id(probe)
    check_revert_refuses_wrong_sha256(probe)
    check_revert_accepts_known_id(probe)
    if restore:
        check_revert_restores(probe)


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
        while not self._stop.is_set() and self.context.ok():
            self.executor.spin_once(timeout_sec=0.05)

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
