"""Property-based fuzzing (hypothesis) of everything that parses network input.

Nothing received may raise anything but the contract's refusals: the codec, the message
converters, the supervision core over arbitrary sequences, and the trainer's revert-request
parsing. ``make test`` runs a modest number of examples; for a long run::

    CTRLZ_FUZZ_EXAMPLES=20000 make test PYTEST_ARGS='tests/unit/test_fuzz.py'
"""

import json
import os
import struct

from ctrlz_msgs_py.codec import CheckpointError, decode_checkpoint, decode_checkpoint_meta
from ctrlz_msgs_py.convert import (
    checkpoint_from_msg, evaluation_from_msg, revert_request_from_srv,
)
from ctrlz_msgs_py.records import ContractError, Evaluation
from hypothesis import given, HealthCheck, settings, strategies as st
from rcl_interfaces.msg import Parameter, ParameterValue
from rcl_interfaces.srv import SetParametersAtomically
from std_msgs.msg import Float64MultiArray, MultiArrayDimension, UInt8MultiArray

from ctrlz_ros.core.store import HistoryStore
from ctrlz_ros.core.config import SupervisorConfig
from ctrlz_ros.core.supervision import Dropped, Supervision
from standin import tiny_checkpoint

EXAMPLES = int(os.environ.get('CTRLZ_FUZZ_EXAMPLES', '60'))
FUZZ = settings(max_examples=EXAMPLES, deadline=None, derandomize=EXAMPLES <= 60,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large,
                                       HealthCheck.function_scoped_fixture])
KEY = b'fuzz-key-0123456789'

floats = st.floats(allow_nan=True, allow_infinity=True)
labels = st.one_of(
    st.text(max_size=40),
    st.builds(lambda i: f'checkpoint/{i}', st.integers(-5, 10 ** 20)),
    st.sampled_from(['run/r', 'run/..', 'reevaluation/1', 'reevaluation/0', 'hmac/' + '0' * 64,
                     'hmac/xyz', 'run/a/b', 'checkpoint/01']))
dims = st.lists(st.builds(lambda label, size: MultiArrayDimension(label=label, size=size,
                                                                  stride=size),
                          labels, st.integers(0, 2 ** 32 - 1)), max_size=6)


def evaluation_msg(layout_dims, data):
    msg = Float64MultiArray()
    msg.layout.dim = layout_dims
    msg.data = data
    return msg


@FUZZ
@given(dims, st.lists(floats, max_size=30))
def test_evaluation_converter_only_refuses(layout_dims, data):
    for key in (None, KEY):
        try:
            evaluation = evaluation_from_msg(evaluation_msg(layout_dims, data), max_returns=20,
                                             key=key, namespace='/r')
        except ContractError:
            continue
        assert key is None and 0 < len(evaluation.returns) <= 20


# A valid checkpoint's header, to mutate.
VALID = tiny_checkpoint(3, size=4)
(HEADER_LEN,) = struct.unpack('<Q', VALID[:8])
HEADER = json.loads(VALID[8:8 + HEADER_LEN])

json_values = st.recursive(
    st.one_of(st.none(), st.booleans(), st.integers(-2 ** 70, 2 ** 70), floats,
              st.text(max_size=10)),
    lambda children: st.one_of(st.lists(children, max_size=4),
                               st.dictionaries(st.text(max_size=8), children, max_size=4)),
    max_leaves=20)


def _decode(blob):
    try:
        decode_checkpoint_meta(blob)
    except CheckpointError:
        pass
    try:
        decode_checkpoint(blob)
    except CheckpointError:
        pass


@FUZZ
@given(st.binary(max_size=2048))
def test_codec_refuses_arbitrary_bytes(blob):
    _decode(blob)
    _decode(struct.pack('<Q', len(blob)) + blob)


@FUZZ
@given(st.sampled_from(sorted(HEADER['__metadata__']) + ['actor.weight', '__metadata__', 'x']),
       json_values)
def test_codec_refuses_mutated_headers(field, value):
    header = json.loads(json.dumps(HEADER))
    if field in header:
        header[field] = value
    else:
        header['__metadata__'][field] = value
    try:
        text = json.dumps(header).encode()
    except ValueError:
        return
    _decode(struct.pack('<Q', len(text)) + text + VALID[8 + HEADER_LEN:])


@FUZZ
@given(st.binary(max_size=64), st.integers(0, len(VALID)))
def test_codec_refuses_spliced_bytes(junk, at):
    _decode(VALID[:at] + junk + VALID[at + len(junk):])


@FUZZ
@given(dims, st.binary(max_size=256))
def test_checkpoint_converter_only_refuses(layout_dims, data):
    msg = UInt8MultiArray()
    msg.layout.dim = layout_dims
    msg.data = data
    for key in (None, KEY):
        try:
            checkpoint_from_msg(msg, max_bytes=200, key=key, namespace='/r')
        except ContractError:
            pass


parameter_values = st.builds(
    lambda t, i, d, s: ParameterValue(type=t, integer_value=i, double_value=d, string_value=s),
    st.integers(0, 9), st.integers(-2 ** 63, 2 ** 63 - 1), floats, st.text(max_size=80))
parameters = st.lists(st.builds(
    lambda name, value: Parameter(name=name, value=value),
    st.one_of(st.sampled_from(['checkpoint_id', 'reason', 'rho', 'sha256', 'trigger_id',
                               'hmac']), st.text(max_size=12)),
    parameter_values), max_size=8)


@FUZZ
@given(parameters)
def test_revert_request_parsing_only_refuses(params):
    request = SetParametersAtomically.Request(parameters=params)
    for key in (None, KEY):
        try:
            record = revert_request_from_srv(request, key=key, namespace='/r')
        except ContractError:
            continue
        assert key is None and record.checkpoint_id >= 0


returns = st.lists(st.one_of(st.floats(-1e6, 1e6), st.sampled_from([0.0, 1e149, -1e149])),
                   min_size=1, max_size=12)
steps = st.lists(st.one_of(
    st.tuples(st.just('evaluation'), st.integers(0, 40), returns),
    st.tuples(st.just('reevaluation'), st.integers(0, 40), returns),
    st.tuples(st.just('checkpoint'), st.integers(0, 40), st.integers(0, 40)),
    st.tuples(st.just('garbage'), st.integers(0, 40), st.binary(max_size=64)),
    st.tuples(st.just('revert'), st.booleans(), st.booleans()),
), max_size=25)


@FUZZ
@given(steps, st.sampled_from(['mann_whitney', 'gaussian', 'mean']),
       st.sampled_from([('all', None), ('best_k', 2)]), st.booleans())
def test_supervision_survives_any_sequence(tmp_path_factory, sequence, test, retention, stored):
    store = HistoryStore(tmp_path_factory.mktemp('fuzz')) if stored else None
    # k: the best_k bound, and the best checkpoints whose weights the bound never evicts.
    config = SupervisorConfig(test=test, history=retention[0], k=retention[1] or 1,
                              max_id_step=10, max_weights_bytes=2000, revert_attempts=2)
    s = Supervision('/r', config, store=store)
    now = 0.0
    for kind, a, b in sequence:
        now += 1.0
        try:
            if kind == 'evaluation':
                s.on_evaluation(Evaluation(a, tuple(b)), stamp=now)
            elif kind == 'reevaluation':
                s.on_reevaluation(Evaluation(a, tuple(b), reevaluation=1 + a % 3))
            elif kind == 'checkpoint':
                s.on_checkpoint(a, tiny_checkpoint(b, size=4))
            elif kind == 'garbage':
                s.on_checkpoint(a, b)
            elif s.due_revert(now) is not None:
                s.revert_sent(now)
                s.revert_succeeded() if a else s.revert_failed(now, 'no')
        except Dropped:
            pass
        ids = s.history.ids()
        assert ids == sorted(ids) and len(set(ids)) == len(ids)
        # Weights: the held checkpoints' (bounded) plus at most 8 ahead of their evaluation.
        assert len([c for c in s._weights if c not in s.history]) <= 8
        s.status(now, -1)
    if store is not None:
        again = Supervision('/r', config, store=store)
        assert again.history.ids() == s.history.ids()
        assert (again.evaluations, again.reverts, again.dropped) == (
            s.evaluations, s.reverts, s.dropped)
