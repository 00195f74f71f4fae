"""Pure conversions between the contract's records and standard ROS messages.

Every ``*_from_msg`` function validates and raises :class:`~.records.ContractError` with a
message that says what is wrong; none of them trusts the sender.
"""

import array
import math
import re
from typing import Callable, Dict, Optional, Tuple

from diagnostic_msgs.msg import DiagnosticStatus, KeyValue
from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue, SetParametersResult
from rcl_interfaces.srv import SetParametersAtomically
from std_msgs.msg import Float64, Float64MultiArray, MultiArrayDimension, UInt8MultiArray

from .auth import check_tag, checkpoint_tag, evaluation_tag, revert_tag
from .records import (
    clip, ContractError, DECISION_FIELDS, DecisionRecord, EpisodeReturn, Evaluation,
    RevertRequest, RevertResult, RUN_ID_PATTERN, SupervisorStatus,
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
    if key is not None:
        params.append(_param('hmac', revert_tag(key, namespace, record)))
    return SetParametersAtomically.Request(parameters=params)


_REVERT_TYPES = {
    'checkpoint_id': (ParameterType.PARAMETER_INTEGER, 'integer_value', 'integer'),
    'reason': (ParameterType.PARAMETER_STRING, 'string_value', 'string'),
    'rho': (ParameterType.PARAMETER_DOUBLE, 'double_value', 'double'),
    'sha256': (ParameterType.PARAMETER_STRING, 'string_value', 'string'),
    'trigger_id': (ParameterType.PARAMETER_INTEGER, 'integer_value', 'integer'),
    'hmac': (ParameterType.PARAMETER_STRING, 'string_value', 'string'),
}
#: A longer reason is refused (ours are one sentence); logs show at most 200 characters.
MAX_REASON_CHARS = 4096
_SHA256 = re.compile(r'[0-9a-f]{64}')


def revert_request_from_srv(request: SetParametersAtomically.Request, *,
                            key: Optional[bytes] = None, namespace: str = '') -> RevertRequest:
    """
    Read a revert request.

    :param key: When given, require a valid ``hmac`` for ``<namespace>/ctrlz/revert``.
    :raises ContractError: If ``checkpoint_id`` is missing, an argument is unknown, repeated,
        of the wrong type or out of bounds; :class:`~.auth.AuthError` on a missing or bad hmac.
    """
    if len(request.parameters) > len(_REVERT_TYPES):
        raise ContractError(f'revert request has {len(request.parameters)} arguments, at most '
                            f'{len(_REVERT_TYPES)} expected')
    values = {}
    for param in request.parameters:
        if param.name not in _REVERT_TYPES:
            raise ContractError(
                f'unknown revert argument {param.name[:64]!r}; expected '
                + ', '.join(_REVERT_TYPES))
        if param.name in values:
            raise ContractError(f'revert argument {param.name!r} given twice')
        ptype, field, word = _REVERT_TYPES[param.name]
        if param.value.type != ptype:
            raise ContractError(
                f'revert argument {param.name!r} must be a {word} (type {ptype}), '
                f'got type {param.value.type}')
        values[param.name] = getattr(param.value, field)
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


# -- diagnostics ------------------------------------------------------------------------------

_STATUS_INT = ('checkpoints', 'evaluations', 'reverts', 'failed_reverts', 'dropped_messages')
_STATUS_OPT_INT = ('best_checkpoint', 'last_checkpoint', 'last_revert_target')


def status_name(namespace: str) -> str:
    """:return: The DiagnosticStatus name for a supervised trainer."""
    return f'ctrlz supervisor: {namespace or "/"}'


def status_to_msg(record: SupervisorStatus) -> DiagnosticStatus:
    """:return: The DiagnosticStatus of one supervised trainer."""
    values = [KeyValue(key=k, value=str(getattr(record, k))) for k in _STATUS_INT]
    values += [KeyValue(key=k, value='' if getattr(record, k) is None else str(getattr(record, k)))
               for k in _STATUS_OPT_INT]
    rho = record.last_min_rho
    values.append(KeyValue(key='last_min_rho', value='' if rho is None else f'{rho:.6g}'))
    values.append(KeyValue(key='test', value=record.test))
    values.append(KeyValue(key='threshold', value=f'{record.threshold:.6g}'))
    values += [KeyValue(key=k, value=v) for k, v in record.extra]
    return DiagnosticStatus(level=bytes([record.level]), name=status_name(record.namespace),
                            message=record.message, hardware_id=record.namespace or '/',
                            values=values)


def status_from_msg(msg: DiagnosticStatus) -> SupervisorStatus:
    """
    Read a supervisor's DiagnosticStatus.

    :raises ContractError: If it is not one of ours or a field does not parse.
    """
    prefix = status_name('')[:-1]
    if not msg.name.startswith(prefix):
        raise ContractError(f'not a ctrlz status: {msg.name[:64]!r}')
    kv = {v.key: v.value for v in msg.values}
    known = set(_STATUS_INT) | set(_STATUS_OPT_INT) | {'last_min_rho', 'test', 'threshold'}
    try:
        fields = {k: int(kv.get(k, '0')) for k in _STATUS_INT}
        fields.update({k: (int(kv[k]) if kv.get(k) else None) for k in _STATUS_OPT_INT})
        fields['last_min_rho'] = float(kv['last_min_rho']) if kv.get('last_min_rho') else None
        fields['threshold'] = float(kv.get('threshold', 'nan'))
    except ValueError as exc:
        raise ContractError(f'bad ctrlz status field: {exc}') from None
    level = msg.level[0] if isinstance(msg.level, (bytes, bytearray)) else int(msg.level)
    hardware_id = msg.hardware_id
    return SupervisorStatus(
        namespace='' if hardware_id == '/' else hardware_id, level=level, message=msg.message,
        test=kv.get('test', ''),
        extra=tuple((k, v) for k, v in kv.items() if k not in known), **fields)


def decision_name(namespace: str) -> str:
    """:return: The DiagnosticStatus name of a decision about ``namespace``."""
    return f'ctrlz decision: {namespace or "/"}'


def decision_values(record: DecisionRecord) -> Dict[str, str]:
    """:return: Every field of a decision as text (the KeyValues and the CSV row)."""
    def opt(value, fmt='{}'):
        return '' if value is None else fmt.format(value)
    return {
        'stamp': f'{record.stamp:.6f}', 'namespace': record.namespace or '/',
        'run_id': record.run_id, 'checkpoint': str(record.checkpoint),
        'returns': str(record.returns), 'mean': repr(float(record.mean)),
        'revert': 'true' if record.revert else 'false', 'target': opt(record.target),
        'argmin': opt(record.argmin), 'min_rho': opt(record.min_rho, '{!r}'),
        'compared': str(record.compared), 'test': record.test,
        'threshold': repr(float(record.threshold)), 'reason': record.reason}


def decision_from_values(kv) -> DecisionRecord:
    """
    Read a decision's fields from text (a message's KeyValues or a CSV row).

    :raises ContractError: If a field is missing or does not parse.
    """
    missing = [k for k in DECISION_FIELDS if k not in kv]
    if missing:
        raise ContractError(f'decision without {", ".join(missing)}')

    def opt_int(text):
        return int(text) if text != '' else None
    try:
        ns = kv['namespace']
        revert = {'true': True, 'false': False}[kv['revert']]
        return DecisionRecord(
            namespace='' if ns == '/' else ns, checkpoint=int(kv['checkpoint']), revert=revert,
            target=opt_int(kv['target']), argmin=opt_int(kv['argmin']),
            min_rho=float(kv['min_rho']) if kv['min_rho'] != '' else None,
            compared=int(kv['compared']), test=kv['test'], threshold=float(kv['threshold']),
            mean=float(kv['mean']), returns=int(kv['returns']), reason=kv['reason'],
            run_id=kv['run_id'], stamp=float(kv['stamp']))
    except (KeyError, ValueError) as exc:
        raise ContractError(f'bad decision field: {clip(exc)}') from None


def decision_to_msg(record: DecisionRecord, values=None,
                    into: Optional[DiagnosticStatus] = None) -> DiagnosticStatus:
    """
    :param values: ``decision_values(record)``, when the caller has them already.
    :param into: A message made by this function before, to fill again instead of building a
        new one (a publisher that sends thousands per second: the 14 ``KeyValue`` objects are
        most of the cost). ``publish`` serializes at once, so the message may be refilled as
        soon as it returns.
    :return: The DiagnosticStatus of a decision (level WARN for a revert).
    """
    values = decision_values(record) if values is None else values
    if into is None or [kv.key for kv in into.values] != list(DECISION_FIELDS):
        return DiagnosticStatus(level=bytes([1 if record.revert else 0]),
                                name=decision_name(record.namespace), message=record.reason,
                                hardware_id=record.namespace or '/',
                                values=[KeyValue(key=k, value=values[k])
                                        for k in DECISION_FIELDS])
    into.level = bytes([1 if record.revert else 0])
    into.name = decision_name(record.namespace)
    into.message = record.reason
    into.hardware_id = record.namespace or '/'
    for kv, key in zip(into.values, DECISION_FIELDS):
        kv.value = values[key]
    return into


def decision_from_msg(msg: DiagnosticStatus) -> DecisionRecord:
    """
    Read a decision message.

    :raises ContractError: If it is not a ctrlz decision or a field does not parse.
    """
    if not msg.name.startswith(decision_name('')[:-1]):
        raise ContractError(f'not a ctrlz decision: {clip(msg.name, 64)!r}')
    if len(msg.values) > 4 * len(DECISION_FIELDS):
        raise ContractError(f'decision with {len(msg.values)} values')
    return decision_from_values({v.key: v.value for v in msg.values})
