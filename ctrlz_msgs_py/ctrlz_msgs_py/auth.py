"""Optional message authentication: HMAC-SHA256 under a key shared by trainer and supervisor.

With a key file given to both nodes (``auth_key_file``), every evaluation, checkpoint, revert
request, fetch request and fetch reply carries an HMAC-SHA256 tag (evaluations and checkpoints
as a layout dim labelled ``hmac/<64 hex>``, requests as a string parameter ``hmac``, a fetch
reply as an ``hmac`` field of its JSON), and input without a valid tag is refused. The tag
covers the namespace it was sent to, so a message signed for ``/robot1`` does not verify on
``/robot2``. Each field is length-prefixed before it is hashed, so no two different messages
hash the same bytes.

This authenticates; it does not encrypt. Replays are bounded by what the tags bind: the
supervisor drops ids it holds; a revert request names the trainer run, its target's sha256 and
its trigger, so a restarted trainer (a new run) refuses it and the same process treats a
repeat as done; a fetch reply covers the request's nonce. DDS Security (SROS2) is the
transport-level answer (see the README).
"""

import hashlib
import hmac
import math
import os
import struct
from typing import Iterable

import numpy as np

from .records import ContractError, RevertRequest

#: A key shorter than this is refused: HMAC-SHA256 wants at least 128 bits of secret.
MIN_KEY_BYTES = 16
#: A key file larger than this is refused (it is not a key).
MAX_KEY_BYTES = 4096
TAG_HEX = 64


class AuthError(ContractError):
    """Input without a valid authentication tag, while a key is in force."""


def load_key(path) -> bytes:
    """
    Read a shared key file (any bytes; surrounding whitespace is stripped).

    :raises ValueError: If the file is missing, too short or too long.
    """
    try:
        size = os.path.getsize(path)
        if size > MAX_KEY_BYTES:
            raise ValueError(f'key file {path} is {size} bytes, more than {MAX_KEY_BYTES}')
        with open(path, 'rb') as stream:
            key = stream.read(MAX_KEY_BYTES + 1).strip()
    except OSError as exc:
        raise ValueError(f'cannot read key file {path}: {exc}') from None
    if len(key) < MIN_KEY_BYTES:
        raise ValueError(f'key file {path} holds {len(key)} bytes, at least {MIN_KEY_BYTES} '
                         'needed (e.g. `head -c 32 /dev/urandom | base64 > key`)')
    return key


def _mac(key: bytes, kind: bytes, parts: Iterable[bytes]) -> str:
    mac = hmac.new(key, digestmod=hashlib.sha256)
    for part in (kind, *parts):
        mac.update(struct.pack('<Q', len(part)))
        mac.update(part)
    return mac.hexdigest()


def _text(value) -> bytes:
    return str(value).encode('utf-8', 'surrogatepass')


def evaluation_tag(key: bytes, namespace: str, checkpoint_id: int, run_id: str,
                   reevaluation: int, returns) -> str:
    """:return: The hex HMAC of an evaluation as sent to ``namespace``."""
    data = np.ascontiguousarray(np.asarray(returns, dtype='<f8')).tobytes()
    return _mac(key, b'ctrlz/evaluation/1', (
        _text(namespace), _text(checkpoint_id), _text(run_id), _text(reevaluation), data))


def checkpoint_tag(key: bytes, namespace: str, checkpoint_id: int, blob) -> str:
    """:return: The hex HMAC of a checkpoint message's bytes as sent to ``namespace``."""
    return _mac(key, b'ctrlz/checkpoint/1', (_text(namespace), _text(checkpoint_id),
                                             memoryview(blob).cast('B')))


def revert_tag(key: bytes, namespace: str, request: RevertRequest) -> str:
    """
    :return: The hex HMAC of a revert request to ``<namespace>/ctrlz/revert``: it binds the
        trainer run (a captured request does not verify for a restarted trainer's new run),
        the target and its sha256, and the triggering evaluation.
    """
    rho = '' if math.isnan(request.rho) else repr(float(request.rho))
    return _mac(key, b'ctrlz/revert/2', (
        _text(namespace), _text(request.run_id), _text(request.checkpoint_id),
        _text(request.trigger_id), _text(request.sha256), _text(rho), _text(request.reason)))


def check_tag(expected: str, given: str, what: str) -> None:
    """:raises AuthError: If ``given`` is missing or not ``expected`` (constant time)."""
    if not given:
        raise AuthError(f'{what} is not signed (an hmac is required)')
    if not hmac.compare_digest(expected.encode('ascii'), given.encode('ascii', 'replace')):
        raise AuthError(f'{what} has a bad hmac')


def fetch_tag(key: bytes, namespace: str, select: str, checkpoint_id: int, run_id: str,
              nonce: str = '') -> str:
    """:return: The hex HMAC of a fetch request to ``<namespace>/ctrlz/fetch``."""
    return _mac(key, b'ctrlz/fetch/2', (_text(namespace), _text(select), _text(checkpoint_id),
                                        _text(run_id), _text(nonce)))


def fetch_reply_tag(key: bytes, namespace: str, request: Iterable, reply: Iterable) -> str:
    """
    :return: The hex HMAC of the supervisor's answer to a fetch: it covers the request's
        fields (its nonce among them, so an answer captured earlier does not verify for a new
        request) and every field of the reply.
    """
    return _mac(key, b'ctrlz/fetch-reply/1', (
        _text(namespace), *map(_text, request), b'', *map(_text, reply)))


def finished_tag(key: bytes, namespace: str, run_id: str, env_step: int,
                 last_checkpoint: int, message: str) -> str:
    """:return: The hex HMAC of a trainer's end of run as sent to ``namespace``."""
    return _mac(key, b'ctrlz/finished/1', (_text(namespace), _text(run_id), _text(env_step),
                                            _text(last_checkpoint), _text(message)))


def restore_tag(key: bytes, namespace: str, checkpoint_id: int, blob) -> str:
    """:return: The hex HMAC of a checkpoint sent back on ``<namespace>/ctrlz/restore`` (its own
        kind, so that it never verifies as a trainer's checkpoint, nor the reverse)."""
    return _mac(key, b'ctrlz/restore/1', (_text(namespace), _text(checkpoint_id),
                                          memoryview(blob).cast('B')))
