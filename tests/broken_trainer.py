"""A stand-in trainer with one chosen flaw, to see each conformance check fail.

With ``flaw=None`` it follows the contract (and passes every check); each flaw breaks exactly
one rule. It publishes evaluations and checkpoints 0 and 1 at once (transient-local, so a late
probe still gets them), then one more every ``period_s`` (a timer on its node: an episode
boundary), each checkpoint naming the one its policy derives from (``derived_from``). A revert
it accepts is restored at the next boundary: the policy derives from the target from then on,
and with ``reevaluate`` the target is evaluated again first.
"""

from ctrlz_msgs_py import names
from ctrlz_msgs_py.codec import CheckpointMeta, decode_checkpoint_meta, encode_checkpoint
from ctrlz_msgs_py.convert import (
    checkpoint_to_msg, evaluation_to_msg, revert_request_from_srv, revert_result_to_srv,
)
from ctrlz_msgs_py.qos import CHECKPOINT_QOS, EVALUATION_QOS
from ctrlz_msgs_py.records import ContractError, Evaluation, RevertResult
import numpy as np
from rcl_interfaces.srv import SetParametersAtomically
from std_msgs.msg import Float64MultiArray, UInt8MultiArray

FLAWS = ('bad_label', 'ids_not_increasing', 'corrupt_checkpoint', 'label_mismatch',
         'accepts_unknown', 'ignores_sha256', 'refuses_all', 'no_reason', 'never_restores',
         'cut_reevaluation', 'no_checkpoints', 'uncheckpointed', 'fake_reevaluation')
RETURNS = (1.0, 2.0, 3.0, 4.0)


def checkpoint(checkpoint_id: int, derived_from: int) -> bytes:
    """:return: A valid checkpoint, distinct per id, naming what its policy derives from."""
    return encode_checkpoint(
        {'actor.weight': np.full(64, float(checkpoint_id), dtype=np.float32)},
        CheckpointMeta(checkpoint_id, 'standin', 1000 * checkpoint_id, 'standin',
                       extra={'derived_from': str(derived_from)}))


class BrokenTrainer:
    """
    :param flaw: One of :data:`FLAWS`, or None.
    :param reevaluate: Re-evaluate a restored checkpoint (a correct trainer need not).
    """

    def __init__(self, node, namespace: str, flaw=None, reevaluate: bool = True,
                 period_s: float = 0.25):
        assert flaw is None or flaw in FLAWS
        self.flaw = flaw
        self.reevaluate = reevaluate
        self.node = node
        self.evaluation_pub = node.create_publisher(
            Float64MultiArray, names.evaluation_topic(namespace), EVALUATION_QOS)
        self.checkpoint_pub = node.create_publisher(
            UInt8MultiArray, names.checkpoint_topic(namespace), CHECKPOINT_QOS)
        self.blobs = {}
        self.current = -1  # the checkpoint the policy derives from
        self.next_id = 0
        self._pending = None
        self._reevaluations = 0
        self._publish()
        if flaw == 'ids_not_increasing':
            self.next_id -= 1
            self._publish()
        self._publish()
        node.create_service(SetParametersAtomically, names.revert_service(namespace),
                            self._on_revert)
        # A node timer: it goes with the node at the end of the test.
        node.create_timer(period_s, self._boundary)

    def _publish(self):
        cid, self.next_id = self.next_id, self.next_id + 1
        blob = checkpoint(cid, self.current)
        if self.flaw == 'corrupt_checkpoint' and cid == 1:
            blob = blob[:-8] + b'\x00' * 8  # the tensor bytes no longer match the sha256
        self.blobs[cid] = blob
        # 'uncheckpointed': every odd id's evaluation goes out without its checkpoint.
        if self.flaw != 'no_checkpoints' and not (self.flaw == 'uncheckpointed' and cid % 2):
            self.checkpoint_pub.publish(checkpoint_to_msg(
                cid + 5 if self.flaw == 'label_mismatch' else cid, blob))
        msg = evaluation_to_msg(Evaluation(cid, RETURNS))
        if self.flaw == 'bad_label':
            msg.layout.dim[0].label = f'ckpt-{cid}'
        self.evaluation_pub.publish(msg)
        self.current = cid

    def _boundary(self):
        # The next episode boundary: a revert accepted since is restored (then re-evaluated),
        # and the next evaluation derives from it.
        target, self._pending = self._pending, None
        if target is not None:
            if self.flaw not in ('never_restores', 'fake_reevaluation'):
                self.current = target
            if self.flaw == 'fake_reevaluation' or (
                    self.reevaluate and self.flaw != 'never_restores'):
                self._reevaluate(target)
        self._publish()

    def _answer(self, response, ok, reason):
        if self.flaw == 'no_reason' and not ok:
            reason = ''
        return revert_result_to_srv(RevertResult(ok, reason), response)

    def _on_revert(self, request, response):
        try:
            revert = revert_request_from_srv(request)
        except ContractError as exc:
            return self._answer(response, False, str(exc))
        if self.flaw == 'refuses_all':
            return self._answer(response, False, 'busy')
        if revert.checkpoint_id not in self.blobs and self.flaw != 'accepts_unknown':
            return self._answer(response, False, f'unknown checkpoint {revert.checkpoint_id}')
        if revert.sha256 and self.flaw != 'ignores_sha256' and revert.checkpoint_id in self.blobs:
            actual = decode_checkpoint_meta(self.blobs[revert.checkpoint_id]).sha256
            if revert.sha256 != actual:
                return self._answer(response, False, 'sha256 mismatch')
        self._pending = revert.checkpoint_id  # 'never_restores' takes it, and does nothing
        return self._answer(response, True, 'scheduled')

    def _reevaluate(self, checkpoint_id):
        self._reevaluations += 1
        returns = RETURNS[:-1] if self.flaw == 'cut_reevaluation' else RETURNS
        self.evaluation_pub.publish(evaluation_to_msg(
            Evaluation(checkpoint_id, returns, reevaluation=self._reevaluations)))
