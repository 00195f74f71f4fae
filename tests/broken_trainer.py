"""A stand-in trainer with one chosen flaw, to see each conformance check fail.

With ``flaw=None`` it follows the contract (and passes every check); each flaw breaks exactly
one rule. It publishes evaluations and checkpoints 0 and 1 at once (transient-local, so a late
probe still gets them) and serves the revert service.
"""

from ctrlz_msgs_py import names
from ctrlz_msgs_py.convert import (
    checkpoint_to_msg, evaluation_to_msg, revert_request_from_srv, revert_result_to_srv,
)
from ctrlz_msgs_py.qos import CHECKPOINT_QOS, EVALUATION_QOS
from ctrlz_msgs_py.records import ContractError, Evaluation, RevertResult
from ctrlz_msgs_py.codec import decode_checkpoint_meta
from rcl_interfaces.srv import SetParametersAtomically
from std_msgs.msg import Float64MultiArray, UInt8MultiArray

from standin import tiny_checkpoint

FLAWS = ('bad_label', 'ids_not_increasing', 'corrupt_checkpoint', 'label_mismatch',
         'accepts_unknown', 'ignores_sha256', 'refuses_all', 'no_reason', 'never_restores',
         'cut_reevaluation')
RETURNS = (1.0, 2.0, 3.0, 4.0)


class BrokenTrainer:
    def __init__(self, node, namespace: str, flaw=None):
        assert flaw is None or flaw in FLAWS
        self.flaw = flaw
        self.node = node
        self.evaluation_pub = node.create_publisher(
            Float64MultiArray, names.evaluation_topic(namespace), EVALUATION_QOS)
        self.checkpoint_pub = node.create_publisher(
            UInt8MultiArray, names.checkpoint_topic(namespace), CHECKPOINT_QOS)
        self.blobs = {}
        ids = (0, 1, 1) if flaw == 'ids_not_increasing' else (0, 1)
        for cid in ids:
            blob = tiny_checkpoint(cid)
            if flaw == 'corrupt_checkpoint' and cid == 1:
                blob = blob[:-8] + b'\x00' * 8  # the tensor bytes no longer match the sha256
            self.blobs[cid] = blob
            self.checkpoint_pub.publish(checkpoint_to_msg(
                cid + 5 if flaw == 'label_mismatch' else cid, blob))
            msg = evaluation_to_msg(Evaluation(cid, RETURNS))
            if flaw == 'bad_label':
                msg.layout.dim[0].label = f'ckpt-{cid}'
            self.evaluation_pub.publish(msg)
        self._reevaluations = 0
        node.create_service(SetParametersAtomically, names.revert_service(namespace),
                            self._on_revert)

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
        if self.flaw != 'never_restores':
            # "Restore" at the next episode boundary, then re-evaluate: a moment later.
            # A node timer, one-shot: it goes with the node at the end of the test.
            box = []

            def once(cid=revert.checkpoint_id):
                box[0].cancel()
                self._reevaluate(cid)

            box.append(self.node.create_timer(0.3, once))
        return self._answer(response, True, 'scheduled')

    def _reevaluate(self, checkpoint_id):
        self._reevaluations += 1
        returns = RETURNS[:-1] if self.flaw == 'cut_reevaluation' else RETURNS
        self.evaluation_pub.publish(evaluation_to_msg(
            Evaluation(checkpoint_id, returns, reevaluation=self._reevaluations)))
