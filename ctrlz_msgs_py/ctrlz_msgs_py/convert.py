"""Pure conversions between the contract's records and standard ROS messages: episode returns,
evaluations, checkpoints and the revert service (the supervisor's ``/diagnostics`` messages are
in :mod:`.diagnostics`).

Every ``*_from_msg`` function validates and raises :class:`~.records.ContractError` with a
message that says what is wrong; none of them trusts the sender.
"""

import array
import math
import re
from typing import Callable, Dict, Optional, Tuple

from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue, SetParametersResult
from rcl_interfaces.srv import SetParametersAtomically
from std_msgs.msg import Float64, Float64MultiArray, MultiArrayDimension, UInt8MultiArray

from .auth import check_tag, checkpoint_tag, evaluation_tag, revert_tag
from .records import (
    ContractError, EpisodeReturn, Evaluation, RevertRequest, RevertResult, RUN_ID_PATTERN,
)

_LABEL = re.compile(r'checkpoint/(0|[1-9][0-9]{0,17})')
#: The tags of layout dims 1..: each at most once, in any order, size 1 (stride 1).
TAGS = {
    'reevaluation': re.compile(r'[1-9][0-9]{0,8}'),
    'run': re.compile(RUN_ID_PATTERN),
    'hmac': re.compile(r'[0-9a-f]{64}'),
}
#: Bounds checked before any label is matched.
MAX_DIMS = 1 + len(TAGS)
MAX_LABEL_CHARS = 160


def checkpoint_label(checkpoint_id: int) -> str:
    """:return: ``checkpoint/<id>``, the ``layout.dim[0].label`` of evaluations and checkpoints."""
    return f'checkpoint/{int(checkpoint_id)}'


def _dims(layout):
    dims = layout.dim
    if len(dims) > MAX_DIMS:
        raise ContractError(f'layout has {len(dims)} dims, at most {MAX_DIMS} expected')
    for dim in dims:
        if len(dim.label) > MAX_LABEL_CHARS:
            raise ContractError(f'layout label of {len(dim.label)} chars: at most '
                                f'{MAX_LABEL_CHARS}')
    return dims


def parse_checkpoint_label(layout) -> int:
    """
    Read the checkpoint id from a MultiArrayLayout.

    :param layout: ``msg.layout`` of a Float64MultiArray or UInt8MultiArray.
    :return: The checkpoint id.
    :raises ContractError: If ``dim[0].label`` is missing or not ``checkpoint/<id>``.
    """
    dims = _dims(layout)
    if not dims:
        raise ContractError('layout has no dim: expected dim[0].label "checkpoint/<id>"')
    label = dims[0].label
    match = _LABEL.fullmatch(label)
    if not match:
        raise ContractError(f'bad label {label[:64]!r}: expected "checkpoint/<id>"')
    return int(match.group(1))


def is_signed(layout) -> bool:
    """:return: Whether a message's layout carries an ``hmac/`` tag (checked or not)."""
    return any(dim.label.startswith('hmac/') for dim in layout.dim[1:MAX_DIMS])


def parse_tags(layout, allowed=tuple(TAGS)) -> Dict[str, str]:
    """
    Read the ``<tag>/<value>`` labels of layout dims 1.. (order-independent).

    :param allowed: The tags this message may carry.
    :return: Value by tag, for the tags present.
    :raises ContractError: On an unknown or repeated tag, or a value of the wrong form.
    """
    tags = {}
    for dim in _dims(layout)[1:]:
        tag, _, value = dim.label.partition('/')
        if tag not in allowed:
            raise ContractError(f'unknown layout tag {dim.label[:64]!r}: expected '
                                + ', '.join(f'"{t}/..."' for t in allowed))
        if tag in tags:
            raise ContractError(f'layout tag {tag!r} given twice')
        if not TAGS[tag].fullmatch(value):
            raise ContractError(f'bad {tag} tag {dim.label[:64]!r}: expected {tag}/'
                                f'{TAGS[tag].pattern}')
        tags[tag] = value
    return tags


def check_layout_sizes(layout, length: int, what: str) -> None:
    """
    :raises ContractError: Unless ``dim[0]`` has ``size = stride = length`` (the data's) and
        every tag dim ``size = stride = 1``, as the contract says.
    """
    dims = layout.dim
    if (dims[0].size, dims[0].stride) != (length, length):
        raise ContractError(f'{what}: layout dim 0 says size {dims[0].size}, stride '
                            f'{dims[0].stride}; the data holds {length}')
    for dim in dims[1:]:
        if (dim.size, dim.stride) != (1, 1):
            raise ContractError(f'{what}: layout tag {dim.label[:64]!r} must have size 1, '
                                f'stride 1')


def parse_reevaluation_label(layout) -> int:
    """
    :return: n of a ``reevaluation/<n>`` label in dims 1.., or 0 when there is none.
    :raises ContractError: On a bad tag (see :func:`parse_tags`).
    """
    return int(parse_tags(layout).get('reevaluation', 0))


def _layout(msg, checkpoint_id: int, size: int):
    msg.layout.dim = [MultiArrayDimension(label=checkpoint_label(checkpoint_id), size=size,
                                          stride=size)]
    msg.layout.data_offset = 0


def _tag(msg, tag: str, value) -> None:
    msg.layout.dim.append(MultiArrayDimension(label=f'{tag}/{value}', size=1, stride=1))


# -- episode return ---------------------------------------------------------------------------

def episode_return_to_msg(record: EpisodeReturn) -> Float64:
    """:return: The std_msgs/Float64 of an episode return."""
    return Float64(data=float(record.value))


def episode_return_from_msg(msg: Float64) -> EpisodeReturn:
    """:return: The episode return carried by a std_msgs/Float64."""
    return EpisodeReturn(value=float(msg.data))


# -- evaluation -------------------------------------------------------------------------------

def evaluation_to_msg(record: Evaluation, *, key: Optional[bytes] = None,
                      namespace: str = '') -> Float64MultiArray:
    """
    :param key: Sign with this shared key (an ``hmac/<hex>`` dim), for ``namespace``.
    :return: The std_msgs/Float64MultiArray of an evaluation: dim[0] ``checkpoint/<id>``,
        then ``reevaluation/<n>`` for a re-evaluation, ``run/<id>`` when the run is known and
        ``hmac/<hex>`` when signed (each size 1, stride 1).
    """
    msg = Float64MultiArray()
    _layout(msg, record.checkpoint_id, len(record.returns))
    if record.reevaluation:
        _tag(msg, 'reevaluation', int(record.reevaluation))
    if record.run_id:
        _tag(msg, 'run', record.run_id)
    if key is not None:
        _tag(msg, 'hmac', evaluation_tag(key, namespace, record.checkpoint_id, record.run_id,
                                         record.reevaluation, record.returns))
    msg.data = array.array('d', record.returns)
    return msg


def evaluation_from_msg(msg: Float64MultiArray, *, max_returns: int = 100_000,
                        key: Optional[bytes] = None, namespace: str = '') -> Evaluation:
    """
    Read an evaluation.

    :param msg: The message from ``<ns>/ctrlz/evaluation``.
    :param max_returns: Refuse larger evaluations (a bound on memory per message).
    :param key: When given, require a valid ``hmac`` tag for ``namespace``.
    :return: The evaluation.
    :raises ContractError: On a bad label or tag, no returns, too many, a non-finite or
        out-of-bound return; :class:`~.auth.AuthError` on a missing or bad hmac.
    """
    checkpoint_id = parse_checkpoint_label(msg.layout)
    tags = parse_tags(msg.layout)
    if len(msg.data) > max_returns:
        raise ContractError(
            f'evaluation of checkpoint {checkpoint_id} has {len(msg.data)} returns, more than '
            f'the limit {max_returns}')
    check_layout_sizes(msg.layout, len(msg.data), f'evaluation of checkpoint {checkpoint_id}')
    evaluation = Evaluation(checkpoint_id=checkpoint_id, returns=tuple(msg.data),
                            reevaluation=int(tags.get('reevaluation', 0)),
                            run_id=tags.get('run', ''))
    if key is not None:
        check_tag(evaluation_tag(key, namespace, checkpoint_id, evaluation.run_id,
                                 evaluation.reevaluation, evaluation.returns),
                  tags.get('hmac', ''), f'evaluation of checkpoint {checkpoint_id}')
    return evaluation


# -- checkpoint -------------------------------------------------------------------------------

def checkpoint_to_msg(checkpoint_id: int, data: bytes, *, key: Optional[bytes] = None,
                      namespace: str = '') -> UInt8MultiArray:
    """
    Wrap checkpoint bytes (from :func:`~.codec.encode_checkpoint`) in a message; with ``key``,
    signed by an ``hmac/<hex>`` dim.

    ``uint8[]`` crosses rclpy as a buffer (milliseconds for megabytes), unlike ``byte[]``.
    """
    return blob_to_msg(checkpoint_id, data, None if key is None else (
        lambda: checkpoint_tag(key, namespace, checkpoint_id, data)))


def checkpoint_from_msg(msg: UInt8MultiArray, *, max_bytes: Optional[int] = None,
                        key: Optional[bytes] = None, namespace: str = '') -> Tuple[int, bytes]:
    """
    Unwrap a checkpoint message; decode the bytes with :func:`~.codec.decode_checkpoint`.

    :param msg: The message from ``<ns>/ctrlz/checkpoint``.
    :param max_bytes: Refuse larger checkpoints.
    :return: The label's checkpoint id and the checkpoint bytes.
    :raises ContractError: On a bad label, an empty or oversized payload;
        :class:`~.auth.AuthError` on a missing or bad hmac when ``key`` is given.
    """
    return blob_from_msg(msg, 'checkpoint', max_bytes, None if key is None else (
        lambda checkpoint_id, data: checkpoint_tag(key, namespace, checkpoint_id, data)))


def blob_to_msg(checkpoint_id: int, data: bytes,
                sign: Optional[Callable[[], str]] = None) -> UInt8MultiArray:
    """
    :return: The ``UInt8MultiArray`` of a checkpoint's bytes: the label, then the ``hmac/<hex>``
        dim that ``sign()`` gives, if any. The checkpoint and the restore topic both carry it.
    """
    msg = UInt8MultiArray()
    _layout(msg, checkpoint_id, len(data))
    if sign is not None:
        _tag(msg, 'hmac', sign())
    msg.data = bytes(data)
    return msg


def blob_from_msg(msg: UInt8MultiArray, what: str, max_bytes: Optional[int],
                  tag: Optional[Callable[[int, bytes], str]] = None) -> Tuple[int, bytes]:
    """
    The inverse of :func:`blob_to_msg`: the label is parsed and the size bounded before the
    bytes are copied, and the hmac, if ``tag`` is given, checked against ``tag(id, bytes)``.

    :param what: Names the payload in errors ("checkpoint", "restored checkpoint").
    :raises ContractError: On a bad label, an empty or oversized payload;
        :class:`~.auth.AuthError` on a missing or bad hmac.
    """
    checkpoint_id = parse_checkpoint_label(msg.layout)
    tags = parse_tags(msg.layout, ('hmac',))
    size = len(msg.data)
    if size == 0:
        raise ContractError(f'{what} {checkpoint_id} message is empty')
    if max_bytes is not None and size > max_bytes:
        raise ContractError(
            f'{what} {checkpoint_id} is {size} bytes, more than the limit {max_bytes}')
    check_layout_sizes(msg.layout, size, f'{what} {checkpoint_id}')
    data = msg.data.tobytes() if hasattr(msg.data, 'tobytes') else bytes(msg.data)
    if tag is not None:
        check_tag(tag(checkpoint_id, data), tags.get('hmac', ''), f'{what} {checkpoint_id}')
    return checkpoint_id, data


# -- revert service ---------------------------------------------------------------------------

def _param(name: str, value) -> Parameter:
    pv = ParameterValue()
    if isinstance(value, bool):
        raise TypeError('no boolean revert arguments')
    if isinstance(value, int):
        pv.type, pv.integer_value = ParameterType.PARAMETER_INTEGER, value
    elif isinstance(value, float):
        pv.type, pv.double_value = ParameterType.PARAMETER_DOUBLE, value
    else:
        pv.type, pv.string_value = ParameterType.PARAMETER_STRING, str(value)
    return Parameter(name=name, value=pv)


def revert_request_to_srv(record: RevertRequest, *, key: Optional[bytes] = None,
                          namespace: str = '') -> SetParametersAtomically.Request:
    """:return: The SetParametersAtomically request that asks for a revert (signed with
        ``key`` for ``<namespace>/ctrlz/revert`` when given)."""
    params = [_param('checkpoint_id', int(record.checkpoint_id)),
              _param('reason', record.reason)]
    if not math.isnan(record.rho):
        params.append(_param('rho', float(record.rho)))
    if record.sha256:
        params.append(_param('sha256', record.sha256))
    if record.trigger_id >= 0:
        params.append(_param('trigger_id', int(record.trigger_id)))
    if record.run_id:
        params.append(_param('run_id', record.run_id))
    if key is not None:
        params.append(_param('hmac', revert_tag(key, namespace, record)))
    return SetParametersAtomically.Request(parameters=params)


_REVERT_TYPES = {
    'checkpoint_id': (ParameterType.PARAMETER_INTEGER, 'integer_value', 'integer'),
    'reason': (ParameterType.PARAMETER_STRING, 'string_value', 'string'),
    'rho': (ParameterType.PARAMETER_DOUBLE, 'double_value', 'double'),
    'sha256': (ParameterType.PARAMETER_STRING, 'string_value', 'string'),
    'trigger_id': (ParameterType.PARAMETER_INTEGER, 'integer_value', 'integer'),
    'run_id': (ParameterType.PARAMETER_STRING, 'string_value', 'string'),
    'hmac': (ParameterType.PARAMETER_STRING, 'string_value', 'string'),
}
#: A longer reason is refused (ours are one sentence); logs show at most 200 characters.
MAX_REASON_CHARS = 4096
_SHA256 = re.compile(r'[0-9a-f]{64}')


def request_arguments(request: SetParametersAtomically.Request, types: Dict[str, tuple],
                      what: str) -> Dict[str, object]:
    """
    The arguments of a request on a SetParametersAtomically service of the contract (the revert
    and fetch services): bounded before it is read, each argument known, once, of its type.

    :param types: ``name -> (ParameterType, value field, type word)`` of the arguments allowed.
    :param what: The service's word in the errors (``revert``, ``fetch``).
    :return: The values by name.
    :raises ContractError: If an argument is unknown, repeated or of the wrong type, or there
        are more than ``types`` names.
    """
    if len(request.parameters) > len(types):
        raise ContractError(f'{what} request has {len(request.parameters)} arguments, at most '
                            f'{len(types)} expected')
    values = {}
    for param in request.parameters:
        if param.name not in types:
            raise ContractError(f'unknown {what} argument {param.name[:64]!r}; expected '
                                + ', '.join(types))
        if param.name in values:
            raise ContractError(f'{what} argument {param.name!r} given twice')
        ptype, field, word = types[param.name]
        if param.value.type != ptype:
            raise ContractError(f'{what} argument {param.name!r} must be a {word} (type '
                                f'{ptype}), got type {param.value.type}')
        values[param.name] = getattr(param.value, field)
    return values


def revert_request_from_srv(request: SetParametersAtomically.Request, *,
                            key: Optional[bytes] = None, namespace: str = '') -> RevertRequest:
    """
    Read a revert request.

    :param key: When given, require a valid ``hmac`` for ``<namespace>/ctrlz/revert``.
    :raises ContractError: If ``checkpoint_id`` is missing, an argument is unknown, repeated,
        of the wrong type or out of bounds; :class:`~.auth.AuthError` on a missing or bad hmac.
    """
    values = request_arguments(request, _REVERT_TYPES, 'revert')
    if 'checkpoint_id' not in values:
        raise ContractError('revert request lacks the integer argument checkpoint_id')
    if len(values.get('reason', '')) > MAX_REASON_CHARS:
        raise ContractError(f'revert reason of {len(values["reason"])} chars: at most '
                            f'{MAX_REASON_CHARS}')
    if values.get('sha256') and not _SHA256.fullmatch(values['sha256']):
        raise ContractError(f'revert sha256 {values["sha256"][:80]!r} is not 64 hex digits')
    tag = values.pop('hmac', '')
    record = RevertRequest(**values)
    if key is not None:
        check_tag(revert_tag(key, namespace, record), tag, 'revert request')
    return record


def revert_result_to_srv(record: RevertResult, response=None) -> SetParametersAtomically.Response:
    """:return: ``response`` (or a new one) with ``result`` set from the record."""
    response = response if response is not None else SetParametersAtomically.Response()
    response.result = SetParametersResult(successful=bool(record.successful),
                                          reason=record.reason)
    return response


def revert_result_from_srv(response: SetParametersAtomically.Response) -> RevertResult:
    """:return: The trainer's answer."""
    return RevertResult(successful=bool(response.result.successful),
                        reason=response.result.reason)
