"""Checkpoints sent back by the supervisor: a trainer resumes, or gets a revert target it evicted.

The supervisor keeps every checkpoint's weights it was sent (in its store, or in memory); a
trainer asks for one back over two standard interfaces:

- ``<ns>/ctrlz/fetch`` (rcl_interfaces/srv/SetParametersAtomically, served by the supervisor):
  named parameters ``select`` (string: ``best``, ``latest`` or ``id``), ``checkpoint_id``
  (integer, for ``id``), ``run_id`` (string, empty = the supervisor's current run of this
  namespace) and ``hmac`` (with a key). The result's ``reason`` is, on success, a one-line JSON
  object ``{"checkpoint_id", "sha256", "run_id", "bytes", "next_checkpoint_id"}``, else why not.
- ``<ns>/ctrlz/restore`` (std_msgs/UInt8MultiArray, published by the supervisor right after it
  answers; QoS ``RESTORE_QOS``): the checkpoint, encoded exactly as on ``<ns>/ctrlz/checkpoint``
  (label ``checkpoint/<id>``, safetensors with the content sha256, an ``hmac/<hex>`` dim of its
  own kind with a key).

Why not the weights in the service response: the only standard response that holds bytes is
``ParameterValue.byte_array_value`` (``byte[]``), which rclpy converts one Python object per byte
(about a second for 2 MB here); ``uint8[]`` crosses as a buffer, on the path the checkpoints
already take. The trainer treats both as untrusted: the reply is bounded and strictly typed
before it is read, the checkpoint is bounded (``max_bytes``) before it is parsed, its hmac is
checked with a key, and it is used only when its id and content sha256 equal the reply's and its
tensors hash to that sha256 (:func:`~.codec.decode_checkpoint`).

This module's wire functions are pure; :class:`CheckpointFetcher` (the trainer side) imports
rclpy when it is created.
"""

from dataclasses import dataclass, field
import json
import re
import secrets
import threading
from typing import Callable, Dict, Optional, Tuple

from rcl_interfaces.msg import ParameterType
from rcl_interfaces.srv import SetParametersAtomically
from std_msgs.msg import UInt8MultiArray

from . import names
from .auth import AuthError, check_tag, fetch_reply_tag, fetch_tag, restore_tag
from .codec import CheckpointError, decode_checkpoint, decode_checkpoint_meta
from .convert import _param, blob_from_msg, blob_to_msg, request_arguments
from .records import _check_id, clip, ContractError, RUN_ID_PATTERN

SELECTS = ('best', 'latest', 'id')
#: A reply's reason longer than this is refused before it is parsed.
MAX_REPLY_CHARS = 4096
#: Default bound on a checkpoint sent back (the supervisor's default max_checkpoint_bytes).
DEFAULT_MAX_BYTES = 256 * 1024 * 1024
_SHA256 = re.compile(r'[0-9a-f]{64}')
_NONCE = re.compile(r'[0-9a-f]{1,64}')
_REPLY_FIELDS = ('checkpoint_id', 'sha256', 'run_id', 'bytes', 'next_checkpoint_id')
_TYPES = {
    'select': (ParameterType.PARAMETER_STRING, 'string_value', 'string'),
    'checkpoint_id': (ParameterType.PARAMETER_INTEGER, 'integer_value', 'integer'),
    'run_id': (ParameterType.PARAMETER_STRING, 'string_value', 'string'),
    'nonce': (ParameterType.PARAMETER_STRING, 'string_value', 'string'),
    'hmac': (ParameterType.PARAMETER_STRING, 'string_value', 'string'),
}


@dataclass(frozen=True)
class FetchRequest:
    """Which stored checkpoint a trainer asks for."""

    select: str = 'best'
    checkpoint_id: int = -1   #: for ``select='id'``
    run_id: str = ''          #: '' = the supervisor's current run of the namespace
    #: Fresh per request (hex): the signed reply covers it, so no earlier reply verifies.
    #: Not part of what is asked (equality), only of one asking.
    nonce: str = field(default='', compare=False)

    def __post_init__(self):
        if self.select not in SELECTS:
            raise ContractError(f'fetch select {clip(self.select, 32)!r}: expected one of '
                                + ', '.join(SELECTS))
        if self.select == 'id':
            _check_id(self.checkpoint_id)
        if self.run_id and not re.fullmatch(RUN_ID_PATTERN, self.run_id):
            raise ContractError(f'bad run id {clip(self.run_id, 64)!r}')
        if self.nonce and not _NONCE.fullmatch(self.nonce):
            raise ContractError(f'fetch nonce {clip(self.nonce, 80)!r} is not 1-64 hex digits')

    def signed_fields(self) -> tuple:
        """:return: What a tag over this request covers."""
        return self.select, self.checkpoint_id, self.run_id, self.nonce


@dataclass(frozen=True)
class FetchReply:
    """The supervisor's answer to a fetch: what it sends on ``<ns>/ctrlz/restore``."""

    checkpoint_id: int
    sha256: str
    run_id: str
    bytes: int
    #: The first id the resumed trainer may use: past every id the supervisor has seen.
    next_checkpoint_id: int

    def __post_init__(self):
        _check_id(self.checkpoint_id)
        _check_id(self.next_checkpoint_id, 'next_checkpoint_id')
        if not isinstance(self.sha256, str) or not _SHA256.fullmatch(self.sha256):
            raise ContractError('fetch reply sha256 is not 64 hex digits')
        if not isinstance(self.run_id, str) or (
                self.run_id and not re.fullmatch(RUN_ID_PATTERN, self.run_id)):
            raise ContractError(f'fetch reply run id {clip(self.run_id, 64)!r} is not valid')
        if isinstance(self.bytes, bool) or not isinstance(self.bytes, int) or self.bytes < 1:
            raise ContractError(f'fetch reply bytes {clip(self.bytes, 32)!r} is not a size')

    def signed_fields(self) -> tuple:
        """:return: What a tag over this reply covers (every field)."""
        return tuple(getattr(self, name) for name in _REPLY_FIELDS)


# -- the service --------------------------------------------------------------------------------

def fetch_request_to_srv(record: FetchRequest, *, key: Optional[bytes] = None,
                         namespace: str = '') -> SetParametersAtomically.Request:
    """:return: The request (signed with ``key`` for ``<namespace>/ctrlz/fetch`` when given)."""
    params = [_param('select', record.select), _param('checkpoint_id', int(record.checkpoint_id))]
    if record.run_id:
        params.append(_param('run_id', record.run_id))
    if record.nonce:
        params.append(_param('nonce', record.nonce))
    if key is not None:
        params.append(_param('hmac', fetch_tag(key, namespace, *record.signed_fields())))
    return SetParametersAtomically.Request(parameters=params)


def fetch_request_from_srv(request, *, key: Optional[bytes] = None,
                           namespace: str = '') -> FetchRequest:
    """
    Read a fetch request.

    :raises ContractError: On unknown, repeated or mistyped arguments;
        :class:`~.auth.AuthError` on a missing or bad hmac when ``key`` is given.
    """
    values = request_arguments(request, _TYPES, 'fetch')
    tag = values.pop('hmac', '')
    record = FetchRequest(**values)
    if key is not None:
        check_tag(fetch_tag(key, namespace, *record.signed_fields()), tag, 'fetch request')
    return record


def fetch_reply_to_srv(reply: Optional[FetchReply], why: str = '', response=None, *,
                       key: Optional[bytes] = None, namespace: str = '',
                       request: Optional[FetchRequest] = None):
    """
    :return: ``response`` with the reply as JSON (success; with ``key``, an ``hmac`` field
        over ``request`` and the reply) or ``why`` (refusal).
    """
    from rcl_interfaces.msg import SetParametersResult

    response = response if response is not None else SetParametersAtomically.Response()
    if reply is None:
        response.result = SetParametersResult(successful=False, reason=clip(why))
    else:
        document = {name: getattr(reply, name) for name in _REPLY_FIELDS}
        if key is not None:
            document['hmac'] = fetch_reply_tag(key, namespace, request.signed_fields(),
                                               reply.signed_fields())
        response.result = SetParametersResult(successful=True,
                                              reason=json.dumps(document, sort_keys=True))
    return response


def fetch_reply_from_srv(response, *, key: Optional[bytes] = None, namespace: str = '',
                         request: Optional[FetchRequest] = None) -> FetchReply:
    """
    :param key: When given, the reply must carry a valid ``hmac`` over ``request`` (the one
        sent, with its nonce) and itself: another process that answers first, or an answer
        captured earlier, is refused.
    :return: The supervisor's reply.
    :raises ContractError: On a refusal (with its reason) or a malformed reply;
        :class:`~.auth.AuthError` on a missing or bad hmac when ``key`` is given (a refusal
        is never signed: with a key it is an unauthenticated answer too).
    """
    reason = response.result.reason
    if len(reason) > MAX_REPLY_CHARS:
        raise ContractError(f'fetch reply of {len(reason)} chars: at most {MAX_REPLY_CHARS}')
    if not response.result.successful:
        error = AuthError if key is not None else ContractError
        raise error(f'the supervisor refused: {clip(reason)}')
    try:
        document = json.loads(reason, parse_constant=_no_constant)
    except ValueError as exc:
        raise ContractError(f'fetch reply is not JSON: {clip(exc)}') from None
    if not isinstance(document, dict) or set(document) - {'hmac'} != set(_REPLY_FIELDS):
        raise ContractError(f'fetch reply must hold exactly {", ".join(_REPLY_FIELDS)} '
                            '(and hmac, when signed)')
    for name in ('checkpoint_id', 'bytes', 'next_checkpoint_id'):
        if isinstance(document[name], bool) or not isinstance(document[name], int):
            raise ContractError(f'fetch reply {name} is not an integer')
    tag = document.pop('hmac', '')
    if not isinstance(tag, str):
        raise ContractError('fetch reply hmac is not a string')
    reply = FetchReply(**document)
    if key is not None:
        check_tag(fetch_reply_tag(key, namespace, request.signed_fields(),
                                  reply.signed_fields()), tag, 'fetch reply')
    return reply


def _no_constant(text):
    raise ValueError(f'{text} is not allowed')


# -- the checkpoint sent back -----------------------------------------------------------------

def restore_to_msg(checkpoint_id: int, data: bytes, *, key: Optional[bytes] = None,
                   namespace: str = '') -> UInt8MultiArray:
    """:return: The message for ``<namespace>/ctrlz/restore`` (signed with ``key``)."""
    return blob_to_msg(checkpoint_id, data, None if key is None else (
        lambda: restore_tag(key, namespace, checkpoint_id, data)))


def restore_from_msg(msg, *, max_bytes: int = DEFAULT_MAX_BYTES, key: Optional[bytes] = None,
                     namespace: str = '') -> Tuple[int, bytes]:
    """
    :return: The label's id and the bytes, bounded before they are copied.
    :raises ContractError: On a bad label, an empty or oversized payload, a bad hmac.
    """
    return blob_from_msg(msg, 'restored checkpoint', max_bytes, None if key is None else (
        lambda checkpoint_id, data: restore_tag(key, namespace, checkpoint_id, data)))


@dataclass(frozen=True)
class Fetched:
    """A checkpoint the supervisor sent back, verified: ready to restore or keep."""

    reply: FetchReply
    blob: bytes


# -- the trainer side ---------------------------------------------------------------------------

class CheckpointFetcher:
    """
    Ask the supervisor for stored checkpoints (on the node's executor; never blocks it).

    :param node: The trainer's node (spun by its owner).
    :param key: The shared HMAC key, or None.
    :param max_bytes: Larger checkpoints are refused unread.
    """

    #: Verified checkpoints kept until their reply arrives (the two may cross).
    KEEP = 2

    def __init__(self, node, *, key: Optional[bytes] = None,
                 max_bytes: int = DEFAULT_MAX_BYTES):
        from .qos import RESTORE_QOS

        ns = node.get_namespace()
        self.namespace = '' if ns == '/' else ns
        self._node = node
        self._key = key
        self._max_bytes = max_bytes
        self._lock = threading.Lock()
        self._received: Dict[Tuple[int, str], bytes] = {}
        self._waiting: Dict[Tuple[int, str], Tuple[FetchReply, Callable]] = {}
        self._in_flight = set()
        #: Sent-back checkpoints refused (bad hmac, size, encoding or hash), for diagnostics.
        self.refused = 0
        #: Fetch answers not believed (with a key: unsigned, badly signed, or a refusal).
        self.unverified = 0
        self._client = node.create_client(SetParametersAtomically,
                                          names.fetch_service(self.namespace))
        self._subscription = node.create_subscription(
            UInt8MultiArray, names.restore_topic(self.namespace), self._on_restore, RESTORE_QOS)

    @property
    def available(self) -> bool:
        """Whether a supervisor serves ``<ns>/ctrlz/fetch`` now."""
        return self._client.service_is_ready()

    def fetch(self, request: FetchRequest,
              done: Callable[[Optional[Fetched], str], None]) -> bool:
        """
        Ask for a checkpoint; ``done(fetched, '')`` or ``done(None, why)`` is called later on
        the executor. :return: False (and no call) when the same request is already in flight.
        """
        with self._lock:
            if request in self._in_flight:
                return False
            self._in_flight.add(request)

        def finish(fetched, why):
            with self._lock:
                self._in_flight.discard(request)
            done(fetched, why)

        if not self._client.service_is_ready():
            finish(None, f'no supervisor serves {names.fetch_service(self.namespace)}')
            return True
        sent = FetchRequest(request.select, request.checkpoint_id, request.run_id,
                            nonce=secrets.token_hex(16))
        future = self._client.call_async(
            fetch_request_to_srv(sent, key=self._key, namespace=self.namespace))
        future.add_done_callback(lambda f: self._on_reply(f, sent, finish))
        return True

    def fetch_wait(self, request: FetchRequest, timeout_s: float,
                   stop: Optional[threading.Event] = None) -> Fetched:
        """
        Fetch from a thread that is not the executor's (the trainer's start-up), waiting up to
        ``timeout_s`` for the service and the checkpoint, or until ``stop`` is set (Ctrl-C).

        With a key, an answer that does not verify (unsigned, badly signed, or any refusal:
        those are never signed) is not believed: the request is sent again until
        ``timeout_s``, so that another process answering first cannot decide the resume.

        :raises ContractError: If nothing verified arrives in time, or the supervisor refuses.
        """
        import time

        deadline = time.monotonic() + timeout_s
        stop = stop if stop is not None else threading.Event()
        while True:
            while not self._client.service_is_ready():
                if time.monotonic() > deadline or stop.is_set():
                    raise ContractError(f'no supervisor serves '
                                        f'{names.fetch_service(self.namespace)} (waited '
                                        f'{timeout_s:g} s)')
                stop.wait(0.05)
            box, event = [], threading.Event()

            def done(fetched, why, box=box, event=event):
                box.append((fetched, why))
                event.set()

            self.fetch(request, done)
            while not event.wait(0.05):
                if time.monotonic() > deadline or stop.is_set():
                    raise ContractError(f'no checkpoint from the supervisor within '
                                        f'{timeout_s:g} s')
            fetched, why = box[0]
            if fetched is not None:
                return fetched
            if self._key is None or time.monotonic() > deadline or stop.wait(0.2):
                raise ContractError(why)

    def _on_reply(self, future, sent: FetchRequest, finish):
        try:
            reply = fetch_reply_from_srv(future.result(), key=self._key,
                                         namespace=self.namespace, request=sent)
        except AuthError as exc:  # with a key: not (provably) the supervisor's answer
            self.unverified += 1
            self._node.get_logger().error(f'fetch answer not believed: {clip(exc)}',
                                          throttle_duration_sec=1.0)
            finish(None, clip(exc))
            return
        except Exception as exc:  # a refusal, a malformed reply, a failed call: all answers
            finish(None, clip(exc))
            return
        key = (reply.checkpoint_id, reply.sha256)
        with self._lock:
            blob = self._received.pop(key, None)
            if blob is None:
                self._waiting[key] = (reply, finish)
                return
        self._deliver(reply, blob, finish)

    @staticmethod
    def _deliver(reply: FetchReply, blob: bytes, finish) -> None:
        run_id = decode_checkpoint_meta(blob).run_id
        if reply.run_id and run_id != reply.run_id:
            finish(None, f'restored checkpoint {reply.checkpoint_id} is of run '
                         f'{clip(run_id, 64)}, the reply said {reply.run_id}')
        else:
            finish(Fetched(reply, blob), '')

    def _on_restore(self, msg):
        try:
            label_id, blob = restore_from_msg(msg, max_bytes=self._max_bytes, key=self._key,
                                              namespace=self.namespace)
            meta = decode_checkpoint(blob).meta  # verifies the content sha256
            if meta.checkpoint_id != label_id:
                raise ContractError(f'label says {label_id}, metadata {meta.checkpoint_id}')
        except (ContractError, CheckpointError) as exc:
            self.refused += 1
            self._node.get_logger().error(f'restored checkpoint refused: {clip(exc)}',
                                          throttle_duration_sec=1.0)
            return
        except Exception as exc:  # total: whatever arrives, the executor goes on
            self.refused += 1
            self._node.get_logger().error(
                f'restored checkpoint refused: {type(exc).__name__}: {clip(exc)}',
                throttle_duration_sec=1.0)
            return
        key = (label_id, meta.sha256)
        with self._lock:
            waiting = self._waiting.pop(key, None)
            if waiting is None:
                self._received[key] = blob
                while len(self._received) > self.KEEP:
                    self._received.pop(next(iter(self._received)))
                return
        reply, finish = waiting
        self._deliver(reply, blob, finish)

    def close(self) -> None:
        self._node.destroy_client(self._client)
        self._node.destroy_subscription(self._subscription)
