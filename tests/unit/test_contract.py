"""The wire contract: names, records, the checkpoint codec and message conversions."""

import json
import math
import struct

from ctrlz_msgs_py import names
from ctrlz_msgs_py.codec import (
    CheckpointError, CheckpointMeta, content_sha256, decode_checkpoint, decode_checkpoint_meta,
    encode_checkpoint, FORMAT_VERSION, verify_checkpoint,
)
from ctrlz_msgs_py.convert import (
    checkpoint_from_msg, checkpoint_to_msg, evaluation_from_msg, evaluation_to_msg,
    revert_request_from_srv, revert_request_to_srv, revert_result_from_srv, revert_result_to_srv,
)
from ctrlz_msgs_py.diagnostics import status_from_msg, status_to_msg
from ctrlz_msgs_py.qos import CHECKPOINT_QOS, EVALUATION_QOS
from ctrlz_msgs_py.records import (
    ContractError, Evaluation, LEVEL_WARN, RevertRequest, RevertResult, SupervisorStatus,
)
import numpy as np
import pytest
from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue
from rcl_interfaces.srv import SetParametersAtomically
from rclpy.qos import DurabilityPolicy, ReliabilityPolicy
from std_msgs.msg import Float64MultiArray, MultiArrayDimension


def meta(cid=3, **kw):
    return CheckpointMeta(checkpoint_id=cid, run_id=kw.pop('run_id', 'run-a'),
                          env_step=kw.pop('env_step', 1234), algorithm='td3', **kw)


def tensors(seed=0):
    rng = np.random.default_rng(seed)
    return {'actor.l1.weight': rng.standard_normal((4, 3)).astype(np.float32),
            'actor_optimizer.state.0.step': np.array(7.0, dtype=np.float32),
            'critic.l1.bias': rng.standard_normal(5),
            'counts': np.arange(4, dtype=np.int64),
            'empty': np.zeros((0, 3), dtype=np.float32)}


# -- names ------------------------------------------------------------------------------------

@pytest.mark.parametrize('given, expected', [
    ('robot1', '/robot1'), ('/robot1', '/robot1'), ('/robot1/', '/robot1'), ('', ''), ('/', ''),
    ('/fleet/arm_2', '/fleet/arm_2')])
def test_namespaces_normalize(given, expected):
    assert names.normalize_namespace(given) == expected


@pytest.mark.parametrize('bad', ['/1robot', '/ro bot', '/a//b', '/ünï', 7])
def test_bad_namespaces_are_refused(bad):
    with pytest.raises(ValueError, match='namespace'):
        names.normalize_namespace(bad)


def test_topic_names_and_discovery():
    assert names.evaluation_topic('/r1') == '/r1/ctrlz/evaluation'
    assert names.checkpoint_topic('r1') == '/r1/ctrlz/checkpoint'
    assert names.episode_return_topic('') == '/ctrlz/episode_return'
    assert names.revert_service('/a/b') == '/a/b/ctrlz/revert'
    assert names.namespace_of_evaluation_topic('/a/b/ctrlz/evaluation') == '/a/b'
    assert names.namespace_of_evaluation_topic('/ctrlz/evaluation') == ''
    assert names.namespace_of_evaluation_topic('/a/ctrlz/checkpoint') is None
    assert names.namespace_of_evaluation_topic('/a/ctrlz/evaluation/x') is None


def test_qos_profiles_keep_the_latest_checkpoint_for_late_joiners():
    assert CHECKPOINT_QOS.durability == DurabilityPolicy.TRANSIENT_LOCAL
    assert CHECKPOINT_QOS.reliability == ReliabilityPolicy.RELIABLE
    assert EVALUATION_QOS.durability == DurabilityPolicy.TRANSIENT_LOCAL
    assert EVALUATION_QOS.depth >= 20


# -- checkpoint codec -------------------------------------------------------------------------

def test_checkpoint_round_trip_is_exact():
    t = tensors()
    blob = encode_checkpoint(t, meta(extra={'config': '{"lr": 0.001}'}))
    ckpt = decode_checkpoint(blob)
    assert ckpt.meta.checkpoint_id == 3 and ckpt.meta.run_id == 'run-a'
    assert ckpt.meta.env_step == 1234 and ckpt.meta.algorithm == 'td3'
    assert ckpt.meta.format_version == FORMAT_VERSION
    assert ckpt.meta.extra == {'config': '{"lr": 0.001}'}
    assert ckpt.meta.sha256 == content_sha256(t)
    assert set(ckpt.tensors) == set(t)
    for name, value in t.items():
        assert ckpt.tensors[name].dtype == value.dtype
        assert ckpt.tensors[name].shape == value.shape  # 0-dim stays 0-dim
        assert ckpt.tensors[name].tobytes() == value.tobytes()
    assert decode_checkpoint_meta(blob) == ckpt.meta


def test_checkpoint_is_safetensors_not_pickle():
    blob = encode_checkpoint(tensors(), meta())
    (n,) = struct.unpack('<Q', blob[:8])
    header = json.loads(blob[8:8 + n])
    assert header['__metadata__']['ctrlz.checkpoint_id'] == '3'
    assert b'\x80\x04' not in blob[:2]  # no pickle protocol header


def test_content_hash_depends_on_content_not_order():
    a = tensors()
    b = dict(reversed(list(a.items())))
    assert content_sha256(a) == content_sha256(b)
    c = dict(a)
    c['counts'] = c['counts'] + 1
    assert content_sha256(a) != content_sha256(c)


@pytest.mark.parametrize('corrupt, message', [
    (lambda b: b'', 'too short'),
    (lambda b: b'\x00' * 3, 'too short'),
    (lambda b: b[:-1], 'truncated'),
    (lambda b: b[:len(b) // 2], 'truncated'),
    (lambda b: b + b'\x00', 'padded'),
    (lambda b: struct.pack('<Q', 10 ** 12) + b[8:], 'header claims'),
    (lambda b: b[:8] + b'{' * (len(b) - 8), 'not (valid )?JSON|nests'),
    (lambda b: bytes(np.random.default_rng(1).integers(0, 256, 4096, dtype=np.uint8)),
     'header claims'),
])
def test_garbage_and_truncation_are_refused(corrupt, message):
    with pytest.raises(CheckpointError, match=message):
        decode_checkpoint(corrupt(encode_checkpoint(tensors(), meta())))


def _rewrite_metadata(blob, edit):
    (n,) = struct.unpack('<Q', blob[:8])
    header = json.loads(blob[8:8 + n])
    edit(header['__metadata__'])
    raw = json.dumps(header).encode()
    raw += b' ' * ((8 - len(raw) % 8) % 8)
    return struct.pack('<Q', len(raw)) + raw + blob[8 + n:]


def test_wrong_version_missing_fields_and_tampering_are_refused():
    blob = encode_checkpoint(tensors(), meta())
    with pytest.raises(CheckpointError, match='version'):
        decode_checkpoint(_rewrite_metadata(
            blob, lambda m: m.__setitem__('ctrlz.format_version', '99')))
    with pytest.raises(CheckpointError, match='lacks ctrlz.run_id'):
        decode_checkpoint(_rewrite_metadata(blob, lambda m: m.pop('ctrlz.run_id')))
    with pytest.raises(CheckpointError, match='non-integer|decimal integer'):
        decode_checkpoint(_rewrite_metadata(
            blob, lambda m: m.__setitem__('ctrlz.env_step', 'many')))
    with pytest.raises(CheckpointError, match='does not match'):
        decode_checkpoint(_rewrite_metadata(
            blob, lambda m: m.__setitem__('ctrlz.sha256', '0' * 64)))
    from safetensors.numpy import save
    with pytest.raises(CheckpointError, match='no metadata'):
        decode_checkpoint(save({'a': np.zeros(2)}))


def test_encode_refuses_bad_metadata():
    with pytest.raises(CheckpointError, match='reserved'):
        encode_checkpoint(tensors(), meta(extra={'ctrlz.sneaky': 'x'}))
    with pytest.raises(CheckpointError, match='checkpoint_id'):
        encode_checkpoint(tensors(), meta(cid=-1))
    with pytest.raises(CheckpointError, match='env_step'):
        encode_checkpoint(tensors(), meta(env_step=1.5))


# -- records and messages ---------------------------------------------------------------------

def test_evaluation_round_trip_and_label():
    record = Evaluation(7, (1.0, 2.5, -3.0))
    msg = evaluation_to_msg(record)
    assert msg.layout.dim[0].label == 'checkpoint/7' and msg.layout.dim[0].size == 3
    assert evaluation_from_msg(msg) == record


@pytest.mark.parametrize('label', ['', 'checkpoint/', 'checkpoint/-1', 'checkpoint/01',
                                   'checkpoint/1.5', 'ckpt/1', 'checkpoint/1/2'])
def test_bad_labels_are_refused(label):
    msg = Float64MultiArray(data=[1.0])
    msg.layout.dim = [MultiArrayDimension(label=label, size=1, stride=1)]
    with pytest.raises(ContractError, match='label'):
        evaluation_from_msg(msg)


def test_evaluation_validation():
    with pytest.raises(ContractError, match='no returns'):
        Evaluation(1, ())
    with pytest.raises(ContractError, match='index 1'):
        Evaluation(1, (1.0, math.nan))
    with pytest.raises(ContractError, match='non-finite'):
        Evaluation(1, (math.inf,))
    with pytest.raises(ContractError, match='integer'):
        Evaluation(True, (1.0,))
    msg = evaluation_to_msg(Evaluation(1, tuple(range(10))))
    with pytest.raises(ContractError, match='more than the limit'):
        evaluation_from_msg(msg, max_returns=5)
    with pytest.raises(ContractError, match='no dim'):
        evaluation_from_msg(Float64MultiArray(data=[1.0]))


def test_checkpoint_message_round_trip_and_limits():
    blob = encode_checkpoint(tensors(), meta())
    cid, data = checkpoint_from_msg(checkpoint_to_msg(3, blob))
    assert cid == 3 and data == blob
    with pytest.raises(ContractError, match='more than the limit'):
        checkpoint_from_msg(checkpoint_to_msg(3, blob), max_bytes=10)
    with pytest.raises(ContractError, match='empty'):
        checkpoint_from_msg(checkpoint_to_msg(3, b''))


def test_revert_request_round_trip():
    record = RevertRequest(4, 'rho 0.01 < 0.1', 0.01, 'ab' * 32)
    assert revert_request_from_srv(revert_request_to_srv(record)) == record
    plain = revert_request_from_srv(revert_request_to_srv(RevertRequest(2)))
    assert plain.checkpoint_id == 2 and math.isnan(plain.rho)


def _request(*params):
    return SetParametersAtomically.Request(parameters=[
        Parameter(name=n, value=ParameterValue(type=t, **{f: v})) for n, t, f, v in params])


@pytest.mark.parametrize('request_, message', [
    (_request(), 'lacks the integer argument checkpoint_id'),
    (_request(('checkpoint_id', ParameterType.PARAMETER_STRING, 'string_value', '3')),
     'must be a integer'),
    (_request(('checkpoint_id', ParameterType.PARAMETER_INTEGER, 'integer_value', -2)),
     '>= 0'),
    (_request(('checkpoint_id', ParameterType.PARAMETER_INTEGER, 'integer_value', 1),
              ('launch', ParameterType.PARAMETER_STRING, 'string_value', 'x')), 'unknown'),
    (_request(('checkpoint_id', ParameterType.PARAMETER_INTEGER, 'integer_value', 1),
              ('checkpoint_id', ParameterType.PARAMETER_INTEGER, 'integer_value', 2)),
     'twice'),
])
def test_bad_revert_requests_are_refused(request_, message):
    with pytest.raises(ContractError, match=message):
        revert_request_from_srv(request_)


def test_revert_result_round_trip():
    response = revert_result_to_srv(RevertResult(False, 'unknown checkpoint 9'))
    assert revert_result_from_srv(response) == RevertResult(False, 'unknown checkpoint 9')


def test_status_round_trip():
    record = SupervisorStatus('/r1', level=LEVEL_WARN, message='reverting', checkpoints=5,
                              evaluations=6, reverts=1, failed_reverts=0, best_checkpoint=3,
                              last_checkpoint=5, last_min_rho=0.03125, last_revert_target=3,
                              dropped_messages=2, test='mann_whitney', threshold=0.1,
                              extra=(('weights', '5'),))
    msg = status_to_msg(record)
    assert msg.name == 'ctrlz supervisor: /r1' and msg.hardware_id == '/r1'
    assert status_from_msg(msg) == record


def test_reevaluation_label_round_trips_and_bad_ones_are_refused():
    msg = evaluation_to_msg(Evaluation(4, (1.0, 2.0), reevaluation=3))
    assert [d.label for d in msg.layout.dim] == ['checkpoint/4', 'reevaluation/3']
    assert evaluation_from_msg(msg) == Evaluation(4, (1.0, 2.0), reevaluation=3)
    plain = evaluation_to_msg(Evaluation(4, (1.0, 2.0)))
    assert len(plain.layout.dim) == 1 and evaluation_from_msg(plain).reevaluation == 0
    for label in ('reevaluation/0', 'reevaluation/-1', 'reevaluation/x', 'color/abc', ''):
        msg.layout.dim[1].label = label
        with pytest.raises(ContractError):
            evaluation_from_msg(msg)
    with pytest.raises(ContractError):
        Evaluation(1, (1.0,), reevaluation=-1)


def test_verify_checkpoint_agrees_with_decoding_and_copies_nothing():
    # The supervisor's route: the content hash from slices of the bytes, no tensors built.
    rng = np.random.default_rng(3)
    dtypes = (np.float32, np.float64, np.float16, np.int64, np.int32, np.int8, np.uint8,
              np.bool_)
    for trial in range(120):
        tensors = {}
        for k in range(int(rng.integers(0, 5))):
            shape = tuple(int(x) for x in rng.integers(0, 4, int(rng.integers(0, 3))))
            dtype = dtypes[int(rng.integers(len(dtypes)))]
            tensors[f't{k}'] = (rng.standard_normal(shape) * 10).astype(dtype)
        blob = encode_checkpoint(tensors, CheckpointMeta(trial, 'run', trial, 'td3'))
        assert verify_checkpoint(blob) == decode_checkpoint(blob).meta
        assert verify_checkpoint(memoryview(blob)) == decode_checkpoint(blob).meta
        if any(a.size for a in tensors.values()):
            flipped = bytearray(blob)
            flipped[-1] ^= 0x01  # the last tensor byte
            for check in (verify_checkpoint, decode_checkpoint):
                with pytest.raises(CheckpointError, match='sha256'):
                    check(bytes(flipped))


def test_verify_checkpoint_refuses_what_decoding_refuses():
    blob = encode_checkpoint({'a': np.arange(4, dtype=np.float32)},
                             CheckpointMeta(1, 'run', 1, 'td3'))
    size = int.from_bytes(blob[:8], 'little')
    header = json.loads(blob[8:8 + size])
    for change, message in ((lambda h: h['a'].update(dtype='BF16'), 'not supported'),
                            (lambda h: h['a'].update(shape=[3]), 'dtype and shape'),
                            (lambda h: h['a'].update(data_offsets=[4, 20]), 'data_offsets|'
                                                                              'truncated')):
        bad = json.loads(json.dumps(header))
        change(bad)
        text = json.dumps(bad).encode()
        data = len(text).to_bytes(8, 'little') + text + blob[8 + size:]
        with pytest.raises(CheckpointError, match=message):
            verify_checkpoint(data)
        with pytest.raises(CheckpointError):
            decode_checkpoint(data)


def test_an_end_of_run_round_trips_signed_and_a_forged_one_is_refused():
    from ctrlz_msgs_py.auth import AuthError
    from ctrlz_msgs_py.diagnostics import finished_from_msg, finished_to_msg, RunFinished
    assert names.finished_topic('/r1') == '/r1/ctrlz/finished'
    done = RunFinished('/r1', 'td3-ab12', 1000, 7, 'budget of 1000 steps reached')
    key = b'k' * 32
    assert finished_from_msg(finished_to_msg(done), '/r1') == done
    assert finished_from_msg(finished_to_msg(done, key=key), '/r1', key=key) == done
    with pytest.raises(AuthError, match='not signed'):
        finished_from_msg(finished_to_msg(done), '/r1', key=key)
    with pytest.raises(AuthError, match='bad hmac'):  # signed for another namespace
        finished_from_msg(finished_to_msg(done, key=key), '/r2', key=key)
    msg = finished_to_msg(done)
    msg.values = msg.values[1:]
    with pytest.raises(ContractError, match='without run_id'):
        finished_from_msg(msg, '/r1')
