"""A scripted stand-in trainer for supervisor tests: it publishes what the test chooses.

It speaks the contract exactly as a real trainer does (same topics, types and QoS, checkpoints
from the real codec) and serves ``<ns>/ctrlz/revert``, recording every call.
"""

import threading

from ctrlz_msgs_py import names
from ctrlz_msgs_py.codec import CheckpointMeta, encode_checkpoint
from ctrlz_msgs_py.convert import (
    checkpoint_to_msg, evaluation_to_msg, revert_request_from_srv, revert_result_to_srv,
)
from ctrlz_msgs_py.qos import CHECKPOINT_QOS, EVALUATION_QOS
from ctrlz_msgs_py.records import ContractError, Evaluation, RevertResult
# The kit's listener, under the name the tests import it by.
from ctrlz_msgs_py.testing import DiagnosticsListener  # noqa: F401
import numpy as np
from rcl_interfaces.srv import SetParametersAtomically
from std_msgs.msg import Float64MultiArray, UInt8MultiArray


def tiny_checkpoint(checkpoint_id: int, size: int = 64, run_id: str = 'standin') -> bytes:
    """:return: A valid checkpoint of ``size`` float32 weights, distinct per id."""
    weights = np.full(size, float(checkpoint_id), dtype=np.float32)
    return encode_checkpoint({'actor.weight': weights},
                             CheckpointMeta(checkpoint_id, run_id, 1000 * checkpoint_id, 'standin'))


class StandInTrainer:
    """Publishes evaluations and checkpoints on demand; serves and records reverts."""

    def __init__(self, node, namespace: str, refuse_first: int = 0, serve: bool = True,
                 run_id: str = 'standin', key=None, respond_after_s: float = 0.0):
        self.node = node
        self.namespace = namespace
        self.run_id = run_id
        self.key = key
        #: (target, trigger) pairs accepted, as the real trainer counts them (idempotent).
        self.accepted = set()
        self.evaluation_pub = node.create_publisher(
            Float64MultiArray, names.evaluation_topic(namespace), EVALUATION_QOS)
        self.checkpoint_pub = node.create_publisher(
            UInt8MultiArray, names.checkpoint_topic(namespace), CHECKPOINT_QOS)
        self.calls = []
        self._lock = threading.Lock()
        self._refuse = refuse_first
        #: Seconds each accepted revert's response is held back (the executor waits too), and
        #: set when a revert request has arrived: a response still on its way.
        self.respond_after_s = respond_after_s
        self.requested = threading.Event()
        #: Set to answer a held response at once (before the test tears the node down).
        self.release = threading.Event()
        self.responses = 0
        self.service = node.create_service(SetParametersAtomically,
                                           names.revert_service(namespace),
                                           self._on_revert) if serve else None

    def _on_revert(self, request, response):
        try:
            record = revert_request_from_srv(request, key=self.key, namespace=self.namespace)
        except ContractError as exc:
            return revert_result_to_srv(RevertResult(False, str(exc)), response)
        with self._lock:
            self.calls.append(record)
            refuse = self._refuse > 0
            self._refuse -= 1 if refuse else 0
        if refuse:
            return revert_result_to_srv(RevertResult(False, 'busy (scripted refusal)'), response)
        with self._lock:
            self.accepted.add((record.checkpoint_id, record.trigger_id))
        self.requested.set()
        if self.respond_after_s:
            self.release.wait(self.respond_after_s)
        with self._lock:
            self.responses += 1
        return revert_result_to_srv(RevertResult(True, 'scheduled'), response)

    def reverts(self):
        with self._lock:
            return list(self.calls)

    def subscribed(self) -> bool:
        return (self.evaluation_pub.get_subscription_count() > 0
                and self.checkpoint_pub.get_subscription_count() > 0)

    def evaluate(self, checkpoint_id: int, returns, weights: bool = True):
        """Publish a checkpoint's weights (optional) and then its evaluation."""
        if weights:
            self.checkpoint_pub.publish(checkpoint_to_msg(
                checkpoint_id, tiny_checkpoint(checkpoint_id, run_id=self.run_id or 'standin'),
                key=self.key, namespace=self.namespace))
        self.evaluation_pub.publish(evaluation_to_msg(
            Evaluation(checkpoint_id, tuple(returns), run_id=self.run_id), key=self.key,
            namespace=self.namespace))

    def reevaluate(self, checkpoint_id: int, returns, n: int):
        """Publish the n-th re-evaluation of a checkpoint (as a trainer does after a revert)."""
        self.evaluation_pub.publish(evaluation_to_msg(
            Evaluation(checkpoint_id, tuple(returns), reevaluation=n, run_id=self.run_id),
            key=self.key, namespace=self.namespace))
