"""The fetch/restore wire (ctrlz_msgs_py.fetching) and the supervisor's choice (ctrlz_ros.serving):
what is sent is what is read, and what a trainer receives is bounded and checked first."""

import json

from ctrlz_msgs_py.auth import AuthError
from ctrlz_msgs_py.fetching import (
    fetch_reply_from_srv, fetch_reply_to_srv, fetch_request_from_srv, fetch_request_to_srv,
    FetchReply, FetchRequest, MAX_REPLY_CHARS, restore_from_msg, restore_to_msg,
)
from ctrlz_msgs_py.convert import checkpoint_to_msg, checkpoint_from_msg
from ctrlz_msgs_py.records import ContractError
from ctrlz_msgs_py.retention import LocalCheckpoint, RevertTargets
from ctrlz_ros.serving import choose, next_id
from ctrlz_ros.core.config import SupervisorConfig
from ctrlz_ros.core.supervision import Supervision
from ctrlz_msgs_py.records import Evaluation
import pytest
from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue
from rcl_interfaces.srv import SetParametersAtomically

from standin import tiny_checkpoint

KEY = b'k' * 32
SHA = 'ab' * 32


def test_a_request_round_trips_signed_and_a_forged_or_mistyped_one_is_refused():
    request = FetchRequest('id', 7, 'run-1')
    srv = fetch_request_to_srv(request, key=KEY, namespace='/r')
    assert fetch_request_from_srv(srv, key=KEY, namespace='/r') == request
    with pytest.raises(AuthError, match='bad hmac'):
        fetch_request_from_srv(srv, key=KEY, namespace='/other')
    with pytest.raises(AuthError, match='not signed'):
        fetch_request_from_srv(fetch_request_to_srv(request), key=KEY, namespace='/r')
    bad = SetParametersAtomically.Request(parameters=[Parameter(name='select', value=ParameterValue(
        type=ParameterType.PARAMETER_INTEGER, integer_value=1))])
    with pytest.raises(ContractError, match="'select' must be a string"):
        fetch_request_from_srv(bad)
    with pytest.raises(ContractError, match='expected one of best, latest, id'):
        FetchRequest('worst')
    with pytest.raises(ContractError, match='must be >= 0'):
        FetchRequest('id', -1)


def test_a_reply_round_trips_and_a_malformed_or_oversized_one_is_refused():
    reply = FetchReply(3, SHA, 'run-1', 1234, 9)
    assert fetch_reply_from_srv(fetch_reply_to_srv(reply)) == reply
    with pytest.raises(ContractError, match='refused: no weights'):
        fetch_reply_from_srv(fetch_reply_to_srv(None, 'no weights held'))

    def raw(reason):
        response = SetParametersAtomically.Response()
        response.result.successful, response.result.reason = True, reason
        return response

    good = json.loads(fetch_reply_to_srv(reply).result.reason)
    for broken, match in (
            ('x' * (MAX_REPLY_CHARS + 1), 'at most'), ('{', 'not JSON'),
            (json.dumps({**good, 'extra': 1}), 'exactly'),
            (json.dumps({**good, 'bytes': 1.5}), 'not an integer'),
            (json.dumps({**good, 'checkpoint_id': True}), 'not an integer'),
            (json.dumps({**good, 'sha256': 'zz'}), '64 hex'),
            (json.dumps({**good, 'bytes': 0}), 'not a size'),
            ('{"checkpoint_id": NaN}', 'not JSON')):
        with pytest.raises(ContractError, match=match):
            fetch_reply_from_srv(raw(broken))


def test_a_restored_checkpoint_is_bounded_before_it_is_read_and_signed_as_its_own_kind():
    blob = tiny_checkpoint(4)
    msg = restore_to_msg(4, blob, key=KEY, namespace='/r')
    assert restore_from_msg(msg, key=KEY, namespace='/r') == (4, blob)
    with pytest.raises(ContractError, match='more than the limit 10'):
        restore_from_msg(msg, max_bytes=10)
    with pytest.raises(AuthError):
        restore_from_msg(restore_to_msg(4, blob), key=KEY, namespace='/r')
    # A trainer's signed checkpoint does not verify as a restore, nor the reverse.
    with pytest.raises(AuthError, match='bad hmac'):
        restore_from_msg(checkpoint_to_msg(4, blob, key=KEY, namespace='/r'), key=KEY,
                         namespace='/r')
    with pytest.raises(AuthError, match='bad hmac'):
        checkpoint_from_msg(msg, key=KEY, namespace='/r')


def test_the_supervisor_sends_the_best_or_latest_held_and_ids_continue_past_early_weights():
    s = Supervision('/r', SupervisorConfig(threshold=0.0))
    for cid, mean in enumerate((1.0, 5.0, 5.0, 2.0)):
        s.on_checkpoint(cid, tiny_checkpoint(cid))
        s.on_evaluation(Evaluation(cid, (mean, mean)))
    assert choose(s, FetchRequest('best')) == (2, '')  # the newest of the best means
    assert choose(s, FetchRequest('latest')) == (3, '')
    assert choose(s, FetchRequest('id', 1)) == (1, '')
    assert choose(s, FetchRequest('id', 9))[0] is None
    assert next_id(s) == 4
    s.on_checkpoint(4, tiny_checkpoint(4))  # weights whose evaluation never came
    assert next_id(s) == 5
    assert choose(Supervision('/e'), FetchRequest('best')) == (
        None, 'no evaluated checkpoint with weights held')


def test_an_adopted_checkpoint_is_kept_for_its_revert_but_never_the_newest():
    targets = RevertTargets(2)
    entry = lambda cid, mean: LocalCheckpoint(cid, b'', f'{cid:064x}', mean, 0)  # noqa: E731
    targets.add(entry(5, 1.0))
    targets.add(entry(6, 2.0))
    targets.adopt(entry(0, -9.0))  # the worst, yet kept: its revert is coming
    assert targets.checkpoints.ids() == [0, 6]
    targets.add(entry(7, 0.0))  # the newest and the adopted one stay
    assert targets.checkpoints.ids() == [0, 7]
    assert targets.request(0, f'{0:064x}')[0]
    targets.adopt(entry(1, -1.0))  # the next adoption unpins the last
    assert targets.checkpoints.ids() == [1, 7]
    one = RevertTargets(1)
    one.add(entry(3, 0.0))
    one.adopt(entry(1, 0.0))  # a bound of 1 is exceeded by the adopted one, not broken
    assert one.checkpoints.ids() == [1, 3]
