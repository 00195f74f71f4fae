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
import math
import json
import re
import struct
from typing import Dict, Mapping

import numpy as np

from .records import ContractError, RUN_ID_PATTERN

FORMAT_VERSION = 1
#: Refuse headers larger than this. Real ones are small: our TD3 and DDPG checkpoints (31
#: tensors, the config JSON) have a 3.9 KB header, REINFORCE 2.1 KB; 1 MiB is 250 times that,
#: and parsing it costs milliseconds (16 MiB of header cost seconds and ~800 MB, issue 24).
MAX_HEADER_BYTES = 1024 * 1024
#: A safetensors header nests 3 deep (header, tensor, shape list): refuse deeper JSON before
#: parsing it, so a 2 KB header nested 1000 deep cannot exhaust the parser's stack.
MAX_HEADER_DEPTH = 8
#: Integers in the header and ``ctrlz.*`` ids have at most this many digits.
MAX_INT_DIGITS = 18
#: Refuse a checkpoint of more tensors (ours: 31; a large model with its optimizer's moments a
#: few thousand). Counted in the raw header before it is parsed.
MAX_TENSORS = 4096
_INT_TEXT = re.compile(r'(0|[1-9][0-9]{0,17})')
_SHA256 = re.compile(r'[0-9a-f]{64}')
_ALGORITHM = re.compile(r'[A-Za-z0-9_.:-]{1,64}')

_KEYS = ('format_version', 'checkpoint_id', 'run_id', 'env_step', 'algorithm', 'sha256')
_PREFIX = 'ctrlz.'


class CheckpointError(ContractError):
    """Bytes that are not a valid ctrlz checkpoint (garbage, truncated, wrong version...)."""

    #: The metadata, when it could be read and what failed came after (a bad hash, a bad
    #: layout): the receiver then knows the run without parsing the header again.
    meta = None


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
    if not isinstance(meta.run_id, str) or not re.fullmatch(RUN_ID_PATTERN, meta.run_id):
        raise CheckpointError(f'run_id must match {RUN_ID_PATTERN}, got {meta.run_id!r}')
    if not isinstance(meta.algorithm, str) or not _ALGORITHM.fullmatch(meta.algorithm):
        raise CheckpointError(f'algorithm must match {_ALGORITHM.pattern}, got '
                              f'{meta.algorithm!r}')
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


def json_depth(text: bytes) -> int:
    """
    :return: The deepest nesting of ``[`` and ``{`` outside strings in JSON bytes (vectorised:
        fast on megabytes, and needs no recursion, unlike a parser).
    """
    array = np.frombuffer(text, dtype=np.uint8)
    if array.size == 0:
        return 0
    index = np.arange(array.size)
    backslash = array == 0x5C
    # A quote is real when an even number of backslashes precedes it.
    last_other = np.maximum.accumulate(np.where(backslash, -1, index))
    run_before = np.empty(array.size, dtype=np.int64)
    run_before[0] = 0
    run_before[1:] = index[:-1] - last_other[:-1]
    quote = (array == 0x22) & (run_before % 2 == 0)
    # Inside a string: an odd number of real quotes up to here (the closing one counts out).
    inside = (np.cumsum(quote) % 2 == 1) | quote
    opening = ((array == 0x5B) | (array == 0x7B)) & ~inside
    closing = ((array == 0x5D) | (array == 0x7D)) & ~inside
    depth = np.cumsum(opening.astype(np.int64) - closing.astype(np.int64))
    return int(depth.max()) if depth.size else 0


def _bounded_int(text: str) -> int:
    if len(text.lstrip('-')) > MAX_INT_DIGITS:
        raise ValueError(f'integer of {len(text)} digits in checkpoint header')
    return int(text)


def _no_float(text: str):
    raise ValueError(f'non-integer number {text[:32]!r} in checkpoint header')


def _no_constant(text: str):
    raise ValueError(f'{text} in checkpoint header')


def _is_int(value) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


def _check_text(text: str, what: str) -> None:
    # JSON's \ud800 escapes parse to lone surrogates, which no UTF-8 encoder (the hash, a
    # file name, a log) takes: refused here with a reason rather than deep in the hashing.
    try:
        text.encode('utf-8')
    except UnicodeEncodeError:
        raise CheckpointError(f'checkpoint {what} {text[:64]!r} is not valid Unicode (a lone '
                              'surrogate)') from None


def _read_header(data) -> dict:
    view = memoryview(data).cast('B')
    if len(view) < 8:
        raise CheckpointError(f'checkpoint too short ({len(view)} bytes): not safetensors')
    (header_len,) = struct.unpack('<Q', view[:8])
    if header_len > MAX_HEADER_BYTES or header_len > len(view) - 8:
        raise CheckpointError(
            f'checkpoint header claims {header_len} bytes but {len(view) - 8} follow (at most '
            f'{MAX_HEADER_BYTES}): truncated or not safetensors')
    raw = bytes(view[8:8 + header_len])
    # Every tensor entry has this key, which cannot occur unescaped inside a string: the count
    # bounds the parse before it is paid.
    tensors = raw.count(b'"data_offsets"')
    if tensors > MAX_TENSORS:
        raise CheckpointError(f'checkpoint header lists {tensors} tensors, at most '
                              f'{MAX_TENSORS}')
    depth = json_depth(raw)
    if depth > MAX_HEADER_DEPTH:
        raise CheckpointError(f'checkpoint header nests {depth} deep, at most '
                              f'{MAX_HEADER_DEPTH}: not safetensors')
    try:
        # A safetensors header holds only strings and integers: floats (1e999 is inf),
        # NaN, Infinity and huge integers are refused while parsing.
        header = json.loads(raw.decode('utf-8'), parse_int=_bounded_int, parse_float=_no_float,
                            parse_constant=_no_constant)
    except (UnicodeDecodeError, ValueError, RecursionError) as exc:
        raise CheckpointError(f'checkpoint header is not valid JSON: {str(exc)[:200]}') from None
    if not isinstance(header, dict):
        raise CheckpointError('checkpoint header is not a JSON object')
    if len(header) > MAX_TENSORS:
        raise CheckpointError(f'checkpoint header lists {len(header)} entries, at most '
                              f'{MAX_TENSORS}')
    # The data section must be exactly as long as the tensors claim: catches truncation
    # before the tensor parser sees the bytes.
    end = 0
    for name, info in header.items():
        if name == '__metadata__':
            continue
        _check_text(name, 'tensor name')
        offsets = info.get('data_offsets') if isinstance(info, dict) else None
        if not (isinstance(offsets, list) and len(offsets) == 2 and all(map(_is_int, offsets))
                and 0 <= offsets[0] <= offsets[1]):
            raise CheckpointError(f'checkpoint tensor {name[:64]!r} has no valid data_offsets')
        if not isinstance(info.get('dtype'), str) or not (
                isinstance(info.get('shape'), list) and all(map(_is_int, info['shape']))):
            raise CheckpointError(f'checkpoint tensor {name[:64]!r} has no valid dtype/shape')
        end = max(end, offsets[1])
    if 8 + header_len + end != len(view):
        raise CheckpointError(
            f'checkpoint is {len(view)} bytes but its header describes {8 + header_len + end}: '
            f'truncated or padded')
    return header


def _field(metadata: dict, key: str, pattern, what: str) -> str:
    value = metadata[_PREFIX + key]
    if not isinstance(value, str) or not pattern.fullmatch(value):
        raise CheckpointError(f'checkpoint metadata {_PREFIX + key} must be {what}, got '
                              f'{str(value)[:64]!r}')
    return value


def _meta_from_header(header: dict) -> CheckpointMeta:
    metadata = header.get('__metadata__')
    if not isinstance(metadata, dict):
        raise CheckpointError('checkpoint has no metadata: not a ctrlz checkpoint')
    missing = [k for k in _KEYS if _PREFIX + k not in metadata]
    if missing:
        raise CheckpointError(
            'checkpoint metadata lacks ' + ', '.join(_PREFIX + k for k in missing))
    # safetensors metadata is string to string; anything else is not from our encoder.
    for key, value in metadata.items():
        if not isinstance(value, str):
            raise CheckpointError(f'checkpoint metadata {key[:64]!r} is a '
                                  f'{type(value).__name__}, not a string')
        _check_text(key, 'metadata key')
        _check_text(value, f'metadata {key[:64]!r}')
    version = metadata[_PREFIX + 'format_version']
    if version != str(FORMAT_VERSION):
        raise CheckpointError(
            f'checkpoint format version {version[:16]!r} is not supported (this is version '
            f'{FORMAT_VERSION})')
    checkpoint_id = int(_field(metadata, 'checkpoint_id', _INT_TEXT, 'a decimal integer >= 0'))
    env_step = int(_field(metadata, 'env_step', _INT_TEXT, 'a decimal integer >= 0'))
    return CheckpointMeta(
        checkpoint_id=checkpoint_id,
        run_id=_field(metadata, 'run_id', re.compile(RUN_ID_PATTERN), 'a run id'),
        env_step=env_step,
        algorithm=_field(metadata, 'algorithm', _ALGORITHM, 'a short name'),
        sha256=_field(metadata, 'sha256', _SHA256, '64 hex digits'),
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


#: numpy's dtype strings of the safetensors dtypes numpy holds (as ``content_sha256`` hashes
#: them); others (BF16, F8) cannot be decoded to numpy either.
_DTYPES = {'F64': '<f8', 'F32': '<f4', 'F16': '<f2', 'I64': '<i8', 'I32': '<i4', 'I16': '<i2',
           'I8': '|i1', 'U64': '<u8', 'U32': '<u4', 'U16': '<u2', 'U8': '|u1', 'BOOL': '|b1'}


def verify_checkpoint(data) -> CheckpointMeta:
    """
    Validate a checkpoint and check its content hash, without decoding its tensors.

    The same checks as :func:`decode_checkpoint` (the tensors must tile the data section
    exactly, each as long as its dtype and shape say), and the same ``ctrlz.sha256``, hashed
    straight from slices of ``data``: no copy of the weights, no arrays built. For a receiver
    that holds the bytes (the supervisor) rather than the tensors.

    :param data: The checkpoint's bytes (any buffer).
    :return: Its metadata.
    :raises CheckpointError: As :func:`decode_checkpoint`.
    """
    header = _read_header(data)
    meta = _meta_from_header(header)
    try:
        _verify_tensors(data, header, meta)
    except CheckpointError as exc:
        exc.meta = meta
        raise
    return meta


def _verify_tensors(data, header: dict, meta: CheckpointMeta) -> None:
    view = memoryview(data).cast('B')
    base = 8 + struct.unpack('<Q', view[:8])[0]
    spans, described = [], {}
    for name, info in header.items():
        if name == '__metadata__':
            continue
        dtype = _DTYPES.get(info['dtype'])
        if dtype is None:
            raise CheckpointError(f'checkpoint tensors cannot be read: dtype '
                                  f'{info["dtype"][:16]!r} of {name[:64]!r} is not supported')
        shape = tuple(info['shape'])
        if any(size < 0 for size in shape):
            raise CheckpointError(f'checkpoint tensor {name[:64]!r} has a negative dimension')
        begin, end = info['data_offsets']
        if math.prod(shape) * int(dtype[2:]) != end - begin:
            raise CheckpointError(f'checkpoint tensors cannot be read: {name[:64]!r} spans '
                                  f'{end - begin} bytes, its dtype and shape say otherwise')
        spans.append((begin, end, name))
        described[name] = (dtype, shape, begin, end)
    position = 0
    for begin, end, name in sorted(spans):
        if begin != position:
            raise CheckpointError(f'checkpoint tensors cannot be read: {name[:64]!r} does not '
                                  'follow the previous tensor (gap or overlap)')
        position = end
    digest = hashlib.sha256()
    for name in sorted(described):
        dtype, shape, begin, end = described[name]
        digest.update(name.encode('utf-8') + b'\0')
        digest.update(f'{dtype}{shape}'.encode('ascii') + b'\0')
        digest.update(view[base + begin:base + end])
    actual = digest.hexdigest()
    if actual != meta.sha256:
        raise CheckpointError(
            f'checkpoint {meta.checkpoint_id} content sha256 {actual[:12]}... does not match '
            f'its metadata {meta.sha256[:12]}...')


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
