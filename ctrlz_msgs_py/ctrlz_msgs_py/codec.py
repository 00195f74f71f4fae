"""The checkpoint codec: safetensors bytes with the contract's metadata.

A checkpoint arrives from the network, so it is never unpickled: it is a safetensors file
(a JSON header and raw little-endian tensor data) holding every tensor of the learner's state
(actor, critics, targets, optimizer moments) and, in the header's ``__metadata__``, string
fields ``ctrlz.*``:

========================  ==================================================================
``ctrlz.format_version``  :data:`FORMAT_VERSION`; other versions are refused
``ctrlz.checkpoint_id``   the id of the evaluated, frozen policy
``ctrlz.run_id``          the trainer run that made it
``ctrlz.env_step``        environment steps (training and evaluation) when it was frozen
``ctrlz.algorithm``       e.g. ``td3``, ``ddpg``, ``reinforce``
``ctrlz.sha256``          :func:`content_sha256` of the tensors, checked on decode
========================  ==================================================================

Other metadata keys (not starting with ``ctrlz.``) are the producer's own, e.g. the
hyperparameters in force as JSON; they travel untouched.
"""

from dataclasses import dataclass, field
import hashlib
import json
import struct
from typing import Dict, Mapping

import numpy as np

from .records import ContractError

FORMAT_VERSION = 1
#: Refuse headers larger than this: a real one is a few kilobytes per hundred tensors.
MAX_HEADER_BYTES = 16 * 1024 * 1024

_KEYS = ('format_version', 'checkpoint_id', 'run_id', 'env_step', 'algorithm', 'sha256')
_PREFIX = 'ctrlz.'


class CheckpointError(ContractError):
    """Bytes that are not a valid ctrlz checkpoint (garbage, truncated, wrong version...)."""


@dataclass(frozen=True)
class CheckpointMeta:
    """The contract's metadata of one checkpoint."""

    checkpoint_id: int
    run_id: str
    env_step: int
    algorithm: str
    #: Filled in by :func:`encode_checkpoint`; checked by :func:`decode_checkpoint`.
    sha256: str = ''
    format_version: int = FORMAT_VERSION
    #: The producer's own string metadata (keys must not start with ``ctrlz.``).
    extra: Mapping[str, str] = field(default_factory=dict)


@dataclass(frozen=True)
class Checkpoint:
    """A decoded checkpoint: its metadata and its tensors by name."""

    meta: CheckpointMeta
    tensors: Dict[str, np.ndarray]


def content_sha256(tensors: Mapping[str, np.ndarray]) -> str:
    """
    Hash the content of a checkpoint, independently of how it was serialized.

    Names in sorted order, each with its dtype, shape and little-endian bytes.

    :param tensors: Tensors by name.
    :return: The hex sha256 digest.
    """
    digest = hashlib.sha256()
    for name in sorted(tensors):
        array = np.asarray(tensors[name])
        # np.require keeps 0-dim arrays 0-dim (np.ascontiguousarray would make them 1-dim).
        array = np.require(array.astype(array.dtype.newbyteorder('<'), copy=False),
                           requirements='C')
        digest.update(name.encode('utf-8') + b'\0')
        digest.update(f'{array.dtype.str}{array.shape}'.encode('ascii') + b'\0')
        digest.update(memoryview(array).cast('B') if array.size else b'')
    return digest.hexdigest()


def encode_checkpoint(tensors: Mapping[str, np.ndarray], meta: CheckpointMeta) -> bytes:
    """
    Serialize a checkpoint to safetensors bytes.

    :param tensors: Every tensor of the learner's state, by name (numpy arrays).
    :param meta: Its metadata; ``sha256`` is computed here and any given value is ignored.
    :return: The safetensors bytes, ready for ``<ns>/ctrlz/checkpoint``.
    :raises CheckpointError: On a bad field or a tensor safetensors cannot hold.
    """
    from safetensors.numpy import save

    if isinstance(meta.checkpoint_id, bool) or not isinstance(meta.checkpoint_id, int) \
            or meta.checkpoint_id < 0:
        raise CheckpointError(f'checkpoint_id must be an integer >= 0, got {meta.checkpoint_id!r}')
    if isinstance(meta.env_step, bool) or not isinstance(meta.env_step, int) or meta.env_step < 0:
        raise CheckpointError(f'env_step must be an integer >= 0, got {meta.env_step!r}')
    arrays = {}
    for name, value in tensors.items():
        if not isinstance(name, str) or not name:
            raise CheckpointError(f'tensor names must be non-empty strings, got {name!r}')
        arrays[name] = np.require(np.asarray(value), requirements='C')
    metadata = {}
    for key, value in meta.extra.items():
        if key.startswith(_PREFIX):
            raise CheckpointError(
                f'extra metadata key {key!r} uses the reserved prefix {_PREFIX!r}')
        if not isinstance(value, str):
            raise CheckpointError(f'extra metadata {key!r} must be a string')
        metadata[key] = value
    metadata.update({
        _PREFIX + 'format_version': str(FORMAT_VERSION),
        _PREFIX + 'checkpoint_id': str(meta.checkpoint_id),
        _PREFIX + 'run_id': str(meta.run_id),
        _PREFIX + 'env_step': str(meta.env_step),
        _PREFIX + 'algorithm': str(meta.algorithm),
        _PREFIX + 'sha256': content_sha256(arrays),
    })
    try:
        return save(arrays, metadata=metadata)
    except Exception as exc:  # safetensors raises its own types for unsupported dtypes
        raise CheckpointError(f'cannot serialize checkpoint: {exc}') from None


def _read_header(data) -> dict:
    view = memoryview(data).cast('B')
    if len(view) < 8:
        raise CheckpointError(f'checkpoint too short ({len(view)} bytes): not safetensors')
    (header_len,) = struct.unpack('<Q', view[:8])
    if header_len > MAX_HEADER_BYTES or header_len > len(view) - 8:
        raise CheckpointError(
            f'checkpoint header claims {header_len} bytes but {len(view) - 8} follow: '
            f'truncated or not safetensors')
    try:
        header = json.loads(bytes(view[8:8 + header_len]).decode('utf-8'))
    except (UnicodeDecodeError, ValueError) as exc:
        raise CheckpointError(f'checkpoint header is not JSON: {exc}') from None
    if not isinstance(header, dict):
        raise CheckpointError('checkpoint header is not a JSON object')
    # The data section must be exactly as long as the tensors claim: catches truncation
    # before the tensor parser sees the bytes.
    end = 0
    for name, info in header.items():
        if name == '__metadata__':
            continue
        try:
            end = max(end, int(info['data_offsets'][1]))
        except (TypeError, KeyError, IndexError, ValueError):
            raise CheckpointError(f'checkpoint tensor {name!r} has no valid data_offsets') from None
    if 8 + header_len + end != len(view):
        raise CheckpointError(
            f'checkpoint is {len(view)} bytes but its header describes {8 + header_len + end}: '
            f'truncated or padded')
    return header


def _meta_from_header(header: dict) -> CheckpointMeta:
    metadata = header.get('__metadata__')
    if not isinstance(metadata, dict):
        raise CheckpointError('checkpoint has no metadata: not a ctrlz checkpoint')
    missing = [k for k in _KEYS if _PREFIX + k not in metadata]
    if missing:
        raise CheckpointError(
            'checkpoint metadata lacks ' + ', '.join(_PREFIX + k for k in missing))
    version = metadata[_PREFIX + 'format_version']
    if version != str(FORMAT_VERSION):
        raise CheckpointError(
            f'checkpoint format version {version!r} is not supported (this is version '
            f'{FORMAT_VERSION})')
    try:
        checkpoint_id = int(metadata[_PREFIX + 'checkpoint_id'])
        env_step = int(metadata[_PREFIX + 'env_step'])
    except ValueError as exc:
        raise CheckpointError(f'checkpoint metadata has a non-integer field: {exc}') from None
    if checkpoint_id < 0 or env_step < 0:
        raise CheckpointError('checkpoint_id and env_step must be >= 0')
    return CheckpointMeta(
        checkpoint_id=checkpoint_id,
        run_id=metadata[_PREFIX + 'run_id'],
        env_step=env_step,
        algorithm=metadata[_PREFIX + 'algorithm'],
        sha256=metadata[_PREFIX + 'sha256'],
        format_version=FORMAT_VERSION,
        extra={k: v for k, v in metadata.items() if not k.startswith(_PREFIX)},
    )


def decode_checkpoint_meta(data) -> CheckpointMeta:
    """
    Read and validate a checkpoint's metadata without decoding its tensors.

    :param data: The checkpoint's bytes (any buffer).
    :return: Its metadata.
    :raises CheckpointError: On garbage, truncation, a wrong version or missing fields.
    """
    return _meta_from_header(_read_header(data))


def decode_checkpoint(data, *, verify: bool = True) -> Checkpoint:
    """
    Decode and validate a checkpoint.

    :param data: The checkpoint's bytes (any buffer).
    :param verify: Check the content against the ``ctrlz.sha256`` metadata.
    :return: The checkpoint.
    :raises CheckpointError: On garbage, truncation, a wrong version, missing fields or a
        content hash mismatch.
    """
    from safetensors.numpy import load

    meta = _meta_from_header(_read_header(data))
    try:
        tensors = load(bytes(data))
    except Exception as exc:  # the parser is safe on garbage but raises several types
        raise CheckpointError(f'checkpoint tensors cannot be read: {exc}') from None
    if verify:
        actual = content_sha256(tensors)
        if actual != meta.sha256:
            raise CheckpointError(
                f'checkpoint {meta.checkpoint_id} content sha256 {actual[:12]}... does not match '
                f'its metadata {meta.sha256[:12]}...')
    return Checkpoint(meta=meta, tensors=tensors)
