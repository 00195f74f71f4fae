"""decisions.csv and the decision message: the same fields, bounded, durable, torn-line safe."""

from ctrlz_msgs_py.diagnostics import decision_from_msg, decision_to_msg
from ctrlz_msgs_py.records import ContractError, DECISION_FIELDS, DecisionRecord
from ctrlz_ros.core.decision_log import DecisionLog, DECISIONS, parse_lines, read_decisions
from ctrlz_ros.core.journal import Writer
import pytest


def record(checkpoint=3, revert=True, reason='rho 0.01 < 0.1 against checkpoint 1, "quoted"'):
    return DecisionRecord(namespace='/robot1', checkpoint=checkpoint, revert=revert,
                          target=1 if revert else None, argmin=1, min_rho=0.01, compared=3,
                          test='mann_whitney', threshold=0.1, mean=-12.5, returns=20,
                          reason=reason, run_id='td3-x-s0', stamp=1765766400.25)


def test_message_round_trip_and_level():
    for r in (record(), record(revert=False), DecisionRecord(
            namespace='', checkpoint=0, revert=False, target=None, argmin=None, min_rho=None,
            compared=0, test='mean', threshold=0.0, mean=1.0, returns=1,
            reason='no earlier checkpoint')):
        msg = decision_to_msg(r)
        assert [v.key for v in msg.values] == list(DECISION_FIELDS)
        assert msg.level == bytes([1 if r.revert else 0]) and msg.message == r.reason
        assert decision_from_msg(msg) == r


def test_a_refilled_message_equals_a_new_one():
    first, second = record(), DecisionRecord(
        namespace='', checkpoint=0, revert=False, target=None, argmin=None, min_rho=None,
        compared=0, test='mean', threshold=0.0, mean=1.0, returns=1, reason='no earlier')
    msg = decision_to_msg(first)
    refilled = decision_to_msg(second, into=msg)
    assert refilled is msg and refilled == decision_to_msg(second)
    assert decision_from_msg(refilled) == second
    # Not one of ours (other keys): a new message, the other left alone.
    other = decision_to_msg(first)
    other.values[0].key = 'x'
    assert decision_to_msg(second, into=other) is not other and other.values[0].key == 'x'


def test_bad_messages_are_refused():
    msg = decision_to_msg(record())
    msg.name = 'something else'
    with pytest.raises(ContractError, match='not a ctrlz decision'):
        decision_from_msg(msg)
    msg = decision_to_msg(record())
    msg.values[3].value = 'three'
    with pytest.raises(ContractError, match='bad decision field'):
        decision_from_msg(msg)


def test_csv_rows_are_durable_equal_and_appended_after_a_restart(tmp_path):
    writer = Writer(threaded=False)
    log = DecisionLog(tmp_path, writer)
    log.append(record(1))
    log.append(record(2, revert=False))
    DecisionLog(tmp_path, writer).append(record(3))  # a restarted supervisor: no second header
    text = (tmp_path / DECISIONS).read_text()
    assert text.count('stamp,namespace') == 1
    assert read_decisions(tmp_path / DECISIONS) == [record(1), record(2, revert=False),
                                                    record(3)]


def test_a_torn_last_line_is_skipped_and_ended_on_reopen(tmp_path):
    writer = Writer(threaded=False)
    DecisionLog(tmp_path, writer).append(record(1))
    path = tmp_path / DECISIONS
    with open(path, 'ab') as f:  # killed in the middle of an append
        f.write(b'1765766400.5,/robot1,td3-x-s0,2,20,-1.0,tr')
    assert read_decisions(path) == [record(1)]
    DecisionLog(tmp_path, writer).append(record(3))
    assert read_decisions(path) == [record(1), record(3)]


def test_fields_are_bounded_and_foreign_files_refused(tmp_path):
    writer = Writer(threaded=False)
    DecisionLog(tmp_path, writer).append(record(reason='x' * 5000))
    (row,) = read_decisions(tmp_path / DECISIONS)
    assert len(row.reason) <= 400
    assert parse_lines(['garbage', 'a,b,c', '"unterminated']) == []
    other = tmp_path / 'other.csv'
    other.write_text('a,b\n1,2\n')
    with pytest.raises(ValueError, match='not a decisions.csv'):
        read_decisions(other)
    assert read_decisions(tmp_path / 'missing.csv') == []
