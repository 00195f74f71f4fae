"""The supervisor sends stored checkpoints back: ``<ns>/ctrlz/fetch`` and ``<ns>/ctrlz/restore``.

A trainer restarted with ``resume:=true`` asks for the best (or latest) checkpoint of its
namespace's current run and continues from it; a trainer asked to revert to a checkpoint it has
evicted locally asks for that one (see :mod:`ctrlz_msgs_py.fetching` for the wire). The weights
come from where the supervisor keeps them (its store, or memory), so only checkpoints whose
weights are still held can be sent.

The reply names the first id the trainer may use next: past every id of the run the supervisor
has seen (evaluated, or weights ahead of their evaluation), so a resumed trainer continues its
run's ids and history instead of starting a new run.
"""

from typing import Dict, Optional, Tuple

from ctrlz_msgs_py import names
from ctrlz_msgs_py.auth import AuthError
from ctrlz_msgs_py.codec import CheckpointError, decode_checkpoint_meta
from ctrlz_msgs_py.fetching import (
    fetch_reply_to_srv, fetch_request_from_srv, FetchReply, FetchRequest, restore_to_msg,
)
from ctrlz_msgs_py.qos import RESTORE_QOS
from ctrlz_msgs_py.records import clip, ContractError
from rcl_interfaces.srv import SetParametersAtomically
from std_msgs.msg import UInt8MultiArray

from .core.trainer_runs import TrainerRuns
from .core.supervision import Supervision


def choose(supervision: Supervision, request: FetchRequest) -> Tuple[Optional[int], str]:
    """:return: The id to send (weights held) for ``request``, or ``(None, why not)``."""
    records = [r for r in supervision.history.records()
               if supervision.has_weights(r.checkpoint_id)]
    if request.select == 'id':
        if supervision.has_weights(request.checkpoint_id):
            return request.checkpoint_id, ''
        return None, f'no weights held for checkpoint {request.checkpoint_id}'
    if not records:
        return None, 'no evaluated checkpoint with weights held'
    if request.select == 'latest':
        return max(r.checkpoint_id for r in records), ''
    # Best as the decision ranks a revert target: highest mean, the newest among equals.
    return max(records, key=lambda r: (r.mean, r.checkpoint_id)).checkpoint_id, ''


def next_id(supervision: Supervision) -> int:
    """:return: The first id past every id of the run seen (evaluated or with weights)."""
    last = supervision.history.last_id
    nxt = 0 if last is None else last + 1
    while supervision.has_weights(nxt):  # weights that arrived ahead of their evaluation
        nxt += 1
    return nxt


class CheckpointServer:
    """
    Serve ``<ns>/ctrlz/fetch`` for every watched trainer of a supervisor node.

    :param node: The supervisor node (its executor runs the service).
    :param key: The shared HMAC key, or None.
    """

    def __init__(self, node, key: Optional[bytes] = None):
        self._node = node
        self._key = key
        self._services: Dict[str, object] = {}
        self._publishers: Dict[str, object] = {}
        self._runs: Dict[str, TrainerRuns] = {}
        #: Checkpoints sent back, and fetch requests refused, by namespace (for diagnostics).
        self.sent: Dict[str, int] = {}
        self.refused: Dict[str, int] = {}

    def watch(self, ns: str, runs: TrainerRuns) -> None:
        """Serve the trainer in ``ns``, from its runs."""
        self._runs[ns] = runs
        self.sent[ns] = self.refused[ns] = 0
        self._publishers[ns] = self._node.create_publisher(
            UInt8MultiArray, names.restore_topic(ns), RESTORE_QOS)
        self._services[ns] = self._node.create_service(
            SetParametersAtomically, names.fetch_service(ns),
            lambda request, response, ns=ns: self._on_fetch(ns, request, response))

    def _on_fetch(self, ns: str, request, response):
        # Total: every request gets an answer and the executor goes on.
        fetch = None
        try:
            fetch = fetch_request_from_srv(request, key=self._key, namespace=ns)
            reply, why = self._serve(ns, fetch)
        except ContractError as exc:
            word = 'unauthenticated ' if isinstance(exc, AuthError) else ''
            reply, why = None, f'{word}request: {clip(exc)}'
        except Exception as exc:
            reply, why = None, f'internal error: {type(exc).__name__}: {clip(exc)}'
        if reply is None:
            self.refused[ns] += 1
            self._node.get_logger().warning(f'{ns or "/"}: fetch refused: {why}',
                                            throttle_duration_sec=1.0)
        # Signed over the request (its nonce) and the reply: the trainer believes no other.
        return fetch_reply_to_srv(reply, why, response, key=self._key, namespace=ns,
                                  request=fetch)

    def _serve(self, ns: str, fetch: FetchRequest) -> Tuple[Optional[FetchReply], str]:
        runs = self._runs[ns]
        run_id = fetch.run_id or runs.current_run or ''
        supervision = runs.get(run_id, create=False)
        if supervision is None:
            return None, f'no run {clip(run_id, 64) or "(untagged)"} held for {ns or "/"}'
        checkpoint_id, why = choose(supervision, fetch)
        if checkpoint_id is None:
            return None, why
        blob = supervision.checkpoint_bytes(checkpoint_id)
        if blob is None:
            return None, f'the weights of checkpoint {checkpoint_id} cannot be read'
        try:
            meta = decode_checkpoint_meta(blob)
        except CheckpointError as exc:  # verified on arrival; the disk may have changed since
            return None, f'stored checkpoint {checkpoint_id} is damaged: {clip(exc)}'
        reply = FetchReply(checkpoint_id, meta.sha256, run_id, len(blob), next_id(supervision))
        # Sent before the answer leaves; the trainer matches the two by id and sha256.
        self._publishers[ns].publish(restore_to_msg(checkpoint_id, blob, key=self._key,
                                                    namespace=ns))
        self.sent[ns] += 1
        self._node.get_logger().info(
            f'{ns or "/"}: sent checkpoint {checkpoint_id} back ({fetch.select}, run '
            f'{run_id or "(untagged)"}, {len(blob)} bytes, sha256 {meta.sha256[:16]})')
        return reply, ''
