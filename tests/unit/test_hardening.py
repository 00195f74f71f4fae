"""Hardening (issue 8), pure tier: the six killers, forged data, lost reverts, bounds."""

import json
import struct

from ctrlz_msgs_py.auth import AuthError, load_key
from ctrlz_msgs_py.codec import CheckpointError, decode_checkpoint, json_depth
from ctrlz_msgs_py.convert import (
    checkpoint_from_msg, checkpoint_to_msg, evaluation_from_msg, evaluation_to_msg,
    revert_request_from_srv, revert_request_to_srv,
)
from ctrlz_msgs_py.records import (
    clip, ContractError, Evaluation, LEVEL_ERROR, LEVEL_OK, LEVEL_WARN, RevertRequest,
)
import pytest
from std_msgs.msg import Float64MultiArray, MultiArrayDimension

from ctrlz_ros.core.journal import JOURNAL, load_journal, Writer
from ctrlz_ros.core.trainer_runs import TrainerRuns
from ctrlz_ros.core.store import HistoryStore
from ctrlz_ros.core.config import SupervisorConfig
from ctrlz_ros.core.supervision import Dropped, Supervision
from standin import tiny_checkpoint

KEY = b'k' * 32


def ev(cid, base, n=20, run_id=''):
    return Evaluation(cid, tuple(float(base + j) for j in range(n)), run_id=run_id)


def raw_evaluation(cid, data, *labels):
    msg = Float64MultiArray()
    msg.layout.dim = [MultiArrayDimension(label=f'checkpoint/{cid}', size=len(data),
                                          stride=len(data))]
    msg.layout.dim += [MultiArrayDimension(label=label, size=1, stride=1) for label in labels]
    msg.data = [float(x) for x in data]
    return msg


def with_header(header: bytes, data: bytes = b'') -> bytes:
    return struct.pack('<Q', len(header)) + header + data


def rewrite_metadata(blob: bytes, change) -> bytes:
    (length,) = struct.unpack('<Q', blob[:8])
    header = json.loads(blob[8:8 + length])
    change(header['__metadata__'])
    return with_header(json.dumps(header).encode(), blob[8 + length:])


# -- the six killers of the issue, each a regression test ----------------------------------

def test_killer_1_overflowing_fsum_is_refused():
    with pytest.raises(ContractError, match='beyond the bound'):
        evaluation_from_msg(raw_evaluation(0, [0, 1.7e308, 1.7e308]))
    s = Supervision('/r')
    # Even if a caller skips the contract check, the core refuses (statistics bound).
    with pytest.raises(Dropped, match='beyond the bound'):
        s.on_evaluation(_unchecked(0, [0, 1.7e308, 1.7e308]))
    assert len(s.history) == 0 and s.dropped == 1


def _unchecked(cid, returns):
    # An Evaluation built without __post_init__: what a buggy producer could hand the core.
    evaluation = object.__new__(Evaluation)
    object.__setattr__(evaluation, 'checkpoint_id', cid)
    object.__setattr__(evaluation, 'returns', tuple(returns))
    object.__setattr__(evaluation, 'reevaluation', 0)
    object.__setattr__(evaluation, 'run_id', '')
    return evaluation


def test_killer_2_unserialisable_evaluation_changes_nothing_stored(tmp_path):
    s = Supervision('/r', store=HistoryStore(tmp_path))
    s.on_evaluation(ev(0, 10))
    with pytest.raises(Dropped):
        s.on_evaluation(_unchecked(1, [-1e308, 1e308]))
    assert s.history.ids() == [0] and s.evaluations == 1
    again = Supervision('/r', store=HistoryStore(tmp_path))
    assert again.history.ids() == [0] and again.evaluations == 1 and again.dropped == 1


def test_killer_3_mean_test_on_huge_values_twice_does_not_crash():
    # Before: the first was accepted (mean NaN), the second raised "argmax of an empty sequence".
    with pytest.raises(ContractError, match='beyond the bound'):
        Evaluation(0, (1.7e308, -1.7e308))
    s = Supervision('/r', SupervisorConfig(test='mean'))
    for cid in (0, 1):
        with pytest.raises(Dropped, match='beyond the bound'):
            s.on_evaluation(_unchecked(cid, [1.7e308, -1.7e308]))
    s.on_evaluation(ev(0, 1e149))
    s.on_evaluation(ev(1, 1e149))  # equal means at the bound: rho 0.5, no empty argmax
    assert s.history.ids() == [0, 1]


def test_killer_4_deeply_nested_header_is_refused_before_parsing():
    header = b'{"a":' * 1000 + b'1' + b'}' * 1000
    assert len(header) < 8 * 1024 and json_depth(header) == 1000
    with pytest.raises(CheckpointError, match='nests 1000 deep'):
        decode_checkpoint(with_header(header))


def test_killer_5_float_data_offsets_are_refused():
    header = json.dumps({'__metadata__': {}, 'w': {'dtype': 'F32', 'shape': [1],
                                                    'data_offsets': [0, 1]}})
    header = header.replace('"data_offsets": [0, 1]', '"data_offsets": [0, 1e999]').encode()
    with pytest.raises(CheckpointError, match='not valid JSON'):
        decode_checkpoint(with_header(header))


def test_killer_6_metadata_of_the_wrong_type_is_refused():
    blob = tiny_checkpoint(3)
    bad = rewrite_metadata(blob, lambda m: m.__setitem__('ctrlz.checkpoint_id', [3]))
    with pytest.raises(CheckpointError, match='not a string'):
        decode_checkpoint(bad)
    s = Supervision('/r')
    with pytest.raises(Dropped):
        s.on_checkpoint(3, bad)


@pytest.mark.parametrize('field,value', [
    ('ctrlz.env_step', '1' * 40), ('ctrlz.sha256', 'xyz'), ('ctrlz.run_id', '../../etc'),
    ('ctrlz.algorithm', 'a' * 500), ('ctrlz.checkpoint_id', '-1'), ('ctrlz.checkpoint_id', '01'),
])
def test_metadata_fields_are_strictly_typed(field, value):
    with pytest.raises(CheckpointError):
        decode_checkpoint(rewrite_metadata(tiny_checkpoint(1), lambda m: m.__setitem__(field,
                                                                                       value)))


def test_json_depth_ignores_brackets_in_strings():
    assert json_depth(b'{"a": "[[[[{{{{\\"[[[["}') == 1
    assert json_depth(b'[[["\\\\"]]]') == 3
    assert json_depth(b'') == 0


# -- layout tags ------------------------------------------------------------------------------

def test_tags_are_order_independent_single_and_known():
    a = evaluation_from_msg(raw_evaluation(4, [1, 2], 'run/r1', 'reevaluation/2'))
    b = evaluation_from_msg(raw_evaluation(4, [1, 2], 'reevaluation/2', 'run/r1'))
    assert a == b and a.run_id == 'r1' and a.reevaluation == 2
    with pytest.raises(ContractError, match='given twice'):
        evaluation_from_msg(raw_evaluation(4, [1], 'run/a', 'run/b'))
    with pytest.raises(ContractError, match='unknown layout tag'):
        evaluation_from_msg(raw_evaluation(4, [1], 'color/red'))
    with pytest.raises(ContractError, match='bad run tag'):
        evaluation_from_msg(raw_evaluation(4, [1], 'run/..'))
    with pytest.raises(ContractError, match='at most'):
        evaluation_from_msg(raw_evaluation(4, [1], 'run/' + 'x' * 10_000))
    with pytest.raises(ContractError, match='dims'):
        evaluation_from_msg(raw_evaluation(4, [1], *['run/a'] * 20))


def test_round_trip_with_every_tag():
    record = Evaluation(7, (1.0, 2.0), reevaluation=3, run_id='td3-Hopper-v5-s0-ab12')
    msg = evaluation_to_msg(record, key=KEY, namespace='/r1')
    assert [d.label.split('/')[0] for d in msg.layout.dim] == [
        'checkpoint', 'reevaluation', 'run', 'hmac']
    assert evaluation_from_msg(msg, key=KEY, namespace='/r1') == record


# -- authentication ---------------------------------------------------------------------------

def test_signed_evaluations_verify_and_forgeries_do_not():
    record = Evaluation(1, (5.0, 6.0), run_id='r')
    signed = evaluation_to_msg(record, key=KEY, namespace='/r1')
    assert evaluation_from_msg(signed, key=KEY, namespace='/r1') == record
    with pytest.raises(AuthError, match='not signed'):
        evaluation_from_msg(evaluation_to_msg(record), key=KEY, namespace='/r1')
    with pytest.raises(AuthError, match='bad hmac'):
        evaluation_from_msg(signed, key=b'x' * 32, namespace='/r1')
    with pytest.raises(AuthError, match='bad hmac'):  # signed for another trainer
        evaluation_from_msg(signed, key=KEY, namespace='/r2')
    signed.data[0] = -1000.0  # a collapse forged onto a real evaluation
    with pytest.raises(AuthError, match='bad hmac'):
        evaluation_from_msg(signed, key=KEY, namespace='/r1')


def test_signed_checkpoints_and_revert_requests():
    blob = tiny_checkpoint(2)
    msg = checkpoint_to_msg(2, blob, key=KEY, namespace='/r1')
    assert checkpoint_from_msg(msg, key=KEY, namespace='/r1') == (2, blob)
    with pytest.raises(AuthError):
        checkpoint_from_msg(checkpoint_to_msg(2, blob), key=KEY, namespace='/r1')
    request = RevertRequest(3, reason='rho 0', rho=0.0, trigger_id=9)
    srv = revert_request_to_srv(request, key=KEY, namespace='/r1')
    assert revert_request_from_srv(srv, key=KEY, namespace='/r1') == request
    with pytest.raises(AuthError, match='not signed'):
        revert_request_from_srv(revert_request_to_srv(request), key=KEY, namespace='/r1')
    srv.parameters[0].value.integer_value = 0  # retargeted
    with pytest.raises(AuthError, match='bad hmac'):
        revert_request_from_srv(srv, key=KEY, namespace='/r1')


def test_key_files_are_checked(tmp_path):
    (tmp_path / 'short').write_bytes(b'abc\n')
    (tmp_path / 'good').write_bytes(b'0123456789abcdef0123\n')
    with pytest.raises(ValueError, match='at least'):
        load_key(tmp_path / 'short')
    with pytest.raises(ValueError, match='cannot read'):
        load_key(tmp_path / 'missing')
    assert load_key(tmp_path / 'good') == b'0123456789abcdef0123'


def test_revert_request_bounds():
    with pytest.raises(ContractError, match='reason'):
        revert_request_from_srv(revert_request_to_srv(RevertRequest(1, reason='x' * 5000)))
    with pytest.raises(ContractError, match='sha256'):
        revert_request_from_srv(revert_request_to_srv(RevertRequest(1, sha256='zz')))
    assert len(clip('y' * 16_000_000)) < 240


# -- forged data cannot take over --------------------------------------------------------------

def test_a_huge_id_cannot_switch_supervision_off():
    s = Supervision('/r', SupervisorConfig(max_id_step=1000))
    s.on_evaluation(ev(0, 10))
    with pytest.raises(Dropped, match='jumps'):
        s.on_evaluation(ev(100_000_000_000_000_000, -1000))
    assert s.on_evaluation(ev(1, 20)).checkpoint_id == 1  # real ones still go in


def test_runs_keep_separate_histories(tmp_path):
    store = HistoryStore(tmp_path)
    runs = TrainerRuns('/r', lambda run, st: Supervision('/r', store=st, run_id=run), store)
    for i in range(3):
        runs.get('run-a').on_evaluation(ev(i, 10 * i, run_id='run-a'))
    runs.activate('run-a')
    # A restarted trainer: ids start at 0 again under a new run id and are not dropped.
    assert not runs.get('run-b').on_evaluation(ev(0, 5, run_id='run-b')).revert
    runs.activate('run-b')
    assert runs.current.run_id == 'run-b' and runs.get('run-a').history.ids() == [0, 1, 2]
    reloaded = TrainerRuns('/r', lambda run, st: Supervision('/r', store=st, run_id=run), store)
    assert reloaded.current_run == 'run-b' and len(reloaded) == 2


def test_missed_evaluations_are_counted_from_id_gaps():
    s = Supervision('/r')
    for cid in (2, 3, 7, 8, 12):  # a run's ids start at 0: 0 and 1 were missed too
        s.on_evaluation(ev(cid, cid))
    assert s.missed_evaluations == 2 + 3 + 3
    assert dict(s.status().extra)['missed_evaluations'] == '8'


# -- no revert is lost -------------------------------------------------------------------------

def test_a_decided_plan_survives_a_restart(tmp_path):
    s = Supervision('/r', store=HistoryStore(tmp_path))
    for i in range(3):
        s.on_evaluation(ev(i, 10 * i))
    assert s.on_evaluation(ev(3, -1000)).revert
    # Killed before the trainer accepted: the plan was persisted with the evaluation.
    again = Supervision('/r', store=HistoryStore(tmp_path))
    assert again.plan is not None and again.plan.target_id == 2 and again.plan.trigger_id == 3
    assert again.due_revert(0.0) is again.plan
    again.revert_sent(0.0)
    again.revert_succeeded()
    third = Supervision('/r', store=HistoryStore(tmp_path))
    assert third.plan is None and third.reverts == 1 and third.evaluations == 4


def test_a_plan_is_not_sent_before_it_is_durable(tmp_path):
    writer = Writer(threaded=True)
    s = Supervision('/r', store=HistoryStore(tmp_path), writer=writer)
    for i in range(3):
        s.on_evaluation(ev(i, 10 * i))
    s.on_evaluation(ev(3, -1000))
    assert s.due_revert(0.0, durable=s.plan.ticket - 1) is None
    assert writer.flush(10) and s.due_revert(0.0) is s.plan
    writer.close()


def test_counters_are_in_the_same_line_as_their_record(tmp_path):
    s = Supervision('/r', store=HistoryStore(tmp_path))
    for i in range(5):
        s.on_evaluation(ev(i, i))
    with pytest.raises(Dropped):
        s.on_evaluation(ev(2, 99))
    directory = HistoryStore(tmp_path).namespace_dir('/r')
    records, state, _, problems, _ = load_journal(directory)
    assert sorted(records) == [0, 1, 2, 3, 4] and state['evaluations'] == 5
    assert state['dropped'] == 1 and problems == []
    # A kill in the middle of an append leaves a torn line: dropped at load, nothing else.
    with open(directory / JOURNAL, 'ab') as stream:
        stream.write(b'{"seq": 99, "record": {"checkpoint_id": 5, "ret')
    again = Supervision('/r', store=HistoryStore(tmp_path))
    assert again.history.ids() == [0, 1, 2, 3, 4] and again.evaluations == 5
    assert again.on_evaluation(ev(5, 9)).checkpoint_id == 5


def test_error_clears_after_a_later_success():
    s = Supervision('/r', SupervisorConfig(revert_attempts=1))
    for i in range(3):
        s.on_evaluation(ev(i, 10 * i))
    s.on_evaluation(ev(3, -1000))
    s.revert_sent(0.0)
    assert not s.revert_failed(1.0, 'refused')
    assert s.status().level == LEVEL_ERROR
    s.on_evaluation(ev(4, -2000))
    s.revert_sent(2.0)
    s.revert_succeeded()
    assert s.status().level == LEVEL_OK


def test_stale_by_default_from_the_evaluation_period():
    s = Supervision('/r')
    assert s.status(now=700.0, stale_after_s=-1, watched_since=0.0).level == LEVEL_WARN
    for i, stamp in enumerate((0.0, 10.0, 20.0)):
        s.on_evaluation(ev(i, i), stamp=stamp)
    assert s.auto_stale_after_s() == 30.0
    assert s.status(now=45.0, stale_after_s=-1).level == LEVEL_OK
    assert s.status(now=60.0, stale_after_s=-1).level == LEVEL_WARN
    assert s.status(now=21.0, stale_after_s=-1, publisher_gone=True).level == LEVEL_WARN


# -- bounded weights ---------------------------------------------------------------------------

def test_weights_bound_keeps_the_best_and_the_revert_target(tmp_path):
    for store in (None, HistoryStore(tmp_path)):
        size = len(tiny_checkpoint(0, size=1000))
        s = Supervision('/r', SupervisorConfig(max_weights_bytes=5 * size, k=2), store=store)
        for i in range(20):
            base = 1000 if i == 3 else i  # checkpoint 3 is the best by far
            s.on_checkpoint(i, tiny_checkpoint(i, size=1000))
            s.on_evaluation(ev(i, base))
        assert s.weights_bytes <= 5 * size
        assert s.has_weights(3) and s.has_weights(19) and not s.has_weights(0)
        assert s.weights_evicted == 15
        if store is not None:
            files = list((store.namespace_dir('/r') / 'checkpoints').iterdir())
            assert len(files) == 5


def test_best_k_never_targets_a_checkpoint_evicted_in_the_same_step():
    s = Supervision('/r', SupervisorConfig(history='best_k', k=2))
    for i, base in enumerate([50, 60, 70]):
        s.on_evaluation(ev(i, base))
    decision = s.on_evaluation(ev(3, -1000))  # evicted at once, and it reverts
    assert decision.revert and decision.target_id in s.history.ids()
