"""The supervisor's ``/diagnostics`` messages as records: one status per supervised trainer
(:func:`status_to_msg`) and one decision per judged evaluation (:func:`decision_to_msg`), both
``diagnostic_msgs/DiagnosticStatus``, so that ``rqt_robot_monitor`` and the aggregator show them.

Pure conversions; every ``*_from_msg`` validates and raises :class:`~.records.ContractError`
with what is wrong, trusting no sender.
"""

from typing import Dict, NamedTuple, Optional

from diagnostic_msgs.msg import DiagnosticStatus, KeyValue

from .records import clip, ContractError, DECISION_FIELDS, DecisionRecord, SupervisorStatus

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


class RunFinished(NamedTuple):
    """A trainer's word that its run is over (the budget reached): ``<ns>/ctrlz/finished``, a
    ``DiagnosticStatus`` named ``ctrlz finished: <ns>`` (level OK, ``message`` why, each field
    below a KeyValue, and ``hmac`` with a key)."""

    namespace: str
    run_id: str
    env_step: int
    #: The run's last checkpoint id (-1: none).
    last_checkpoint: int
    message: str


def finished_to_msg(finished: RunFinished, key: Optional[bytes] = None) -> DiagnosticStatus:
    """:return: The message of a trainer's end of run (signed with ``key``)."""
    from .auth import finished_tag
    values = [KeyValue(key='run_id', value=finished.run_id),
              KeyValue(key='env_step', value=str(int(finished.env_step))),
              KeyValue(key='last_checkpoint', value=str(int(finished.last_checkpoint)))]
    if key is not None:
        values.append(KeyValue(key='hmac', value=finished_tag(
            key, finished.namespace, finished.run_id, finished.env_step,
            finished.last_checkpoint, finished.message)))
    return DiagnosticStatus(level=bytes([0]), name=f'ctrlz finished: {finished.namespace or "/"}',
                            message=finished.message, hardware_id=finished.namespace or '/',
                            values=values)


def finished_from_msg(msg: DiagnosticStatus, namespace: str,
                      key: Optional[bytes] = None) -> RunFinished:
    """
    Read a trainer's end of run received on ``namespace``'s topic.

    :raises ContractError: If it is not one, a field does not parse, or (with ``key``) its
        HMAC is missing or wrong.
    """
    from .auth import check_tag, finished_tag
    if not msg.name.startswith('ctrlz finished: ') or len(msg.values) > 8:
        raise ContractError(f'not a ctrlz end of run: {clip(msg.name, 64)!r}')
    values = {v.key: v.value for v in msg.values}
    try:
        env_step, last = int(values['env_step']), int(values['last_checkpoint'])
        run_id = values['run_id']
    except (KeyError, ValueError):
        raise ContractError('end of run without run_id, env_step or last_checkpoint') from None
    finished = RunFinished(namespace, clip(run_id, 128), env_step, last, clip(msg.message))
    if key is not None:
        check_tag(finished_tag(key, namespace, run_id, env_step, last, msg.message),
                  values.get('hmac', ''), 'end of run')
    return finished
