"""Hardening, round 2 (issue 24), pure tier and in-process nodes: revert requests name their
target's sha256 and run, signed messages bind their context, the decision row is durable
before its plan, a keyless forger stays bounded, and each message's cost is bounded."""

import json
import os

from ctrlz_msgs_py.auth import AuthError
from ctrlz_msgs_py.codec import decode_checkpoint_meta
from ctrlz_msgs_py.convert import (
    checkpoint_to_msg, evaluation_to_msg, revert_request_from_srv, revert_request_to_srv,
)
from ctrlz_msgs_py.fetching import (
    fetch_reply_from_srv, fetch_reply_to_srv, fetch_request_from_srv, fetch_request_to_srv,
    FetchReply, FetchRequest,
)
from ctrlz_msgs_py.records import ContractError, Evaluation, RevertRequest
from ctrlz_msgs_py.retention import LocalCheckpoint, RevertTargets
from ctrlz_ros.core.decision_log import DECISIONS, DecisionLog, read_decisions
from ctrlz_ros.core.journal import JOURNAL, Writer
from ctrlz_ros.core.store import HistoryStore
from ctrlz_ros.core.config import SupervisorConfig
from ctrlz_ros.core.supervision import Supervision
from rclpy.task import Future
import pytest

from standin import tiny_checkpoint

KEY = b'k' * 32


def ev(cid, base, n=20, run_id=''):
    return Evaluation(cid, tuple(float(base + j) for j in range(n)), run_id=run_id)


def feed(supervision, cid, base, run_id='standin'):
    blob = tiny_checkpoint(cid, run_id=run_id)
    supervision.on_checkpoint(cid, blob)
    return supervision.on_evaluation(ev(cid, base, run_id=run_id)), blob


# -- 1. every revert request names its target's sha256 ------------------------------------------

def test_a_planned_revert_names_the_targets_sha256_from_memory_and_from_the_store(tmp_path):
    memory = Supervision('/r', run_id='standin')
    blobs = [feed(memory, i, 10 * i)[1] for i in range(3)]
    decision, _ = feed(memory, 3, -1000)
    assert decision.revert and memory.plan.target_id == 2
    assert memory.plan.sha256 == decode_checkpoint_meta(blobs[2]).sha256

    store = HistoryStore(tmp_path).for_run('standin')
    first = Supervision('/r', store=store, run_id='standin')
    blobs = [feed(first, i, 10 * i)[1] for i in range(3)]
    # A restarted supervisor holds the weights on disk only: the sha256 is read from there.
    again = Supervision('/r', store=HistoryStore(tmp_path).for_run('standin'), run_id='standin')
    assert again.on_evaluation(ev(3, -1000, run_id='standin')).revert
    assert again.plan.sha256 == decode_checkpoint_meta(blobs[2]).sha256
    # And the plan, with its sha256, survives a restart of its own.
    third = Supervision('/r', store=HistoryStore(tmp_path).for_run('standin'), run_id='standin')
    assert third.plan.sha256 == again.plan.sha256


def test_the_supervisor_node_sends_the_sha256_and_the_run_with_every_attempt(
        inprocess_supervisor):
    node = inprocess_supervisor('/sha', test='mean')
    sent = []
    client = node._reverts._clients['/sha']

    def call_async(request):
        sent.append(revert_request_from_srv(request))
        return Future()  # never answered: the attempt times out, which is fine here

    client.call_async = call_async
    node._reverts._ready.add('/sha')  # no service in this test: skip the readiness check
    blobs = {}
    for i, base in enumerate((0, 10, 20, -1000)):
        blobs[i] = tiny_checkpoint(i, run_id='run-a')
        node._on_checkpoint('/sha', checkpoint_to_msg(i, blobs[i]))
        node._evaluation_callback('/sha')(evaluation_to_msg(ev(i, base, run_id='run-a')))
    assert len(sent) == 1
    assert sent[0].checkpoint_id == 2 and sent[0].trigger_id == 3
    assert sent[0].sha256 == decode_checkpoint_meta(blobs[2]).sha256
    assert sent[0].run_id == 'run-a'


# -- 2. signed messages bind their context ------------------------------------------------------

def test_a_signed_revert_request_binds_the_run_the_sha256_and_the_trigger():
    request = RevertRequest(2, reason='rho 0', rho=0.0, sha256='ab' * 32, trigger_id=3,
                            run_id='run-a')
    srv = revert_request_to_srv(request, key=KEY, namespace='/r')
    assert revert_request_from_srv(srv, key=KEY, namespace='/r') == request
    for name, value in (('run_id', 'run-b'), ('sha256', 'cd' * 32), ('trigger_id', 4)):
        forged = revert_request_to_srv(RevertRequest(**{**request.__dict__, name: value}))
        forged.parameters.append(srv.parameters[-1])  # the genuine tag on another context
        with pytest.raises(AuthError, match='bad hmac'):
            revert_request_from_srv(forged, key=KEY, namespace='/r')
    with pytest.raises(ContractError, match='bad run id'):
        RevertRequest(1, run_id='../x')


def test_a_resumed_run_answers_requests_triggered_before_its_resume_as_done():
    targets = RevertTargets(4)
    targets.add(LocalCheckpoint(5, b'', 'ab' * 32, 1.0, 0))
    targets.handled_through(9)  # the fetch said: next id 10
    ok, reason = targets.request(5, trigger_id=7)
    assert ok and 'already handled' in reason and targets.pending is None
    assert targets.request(5, trigger_id=10)[0] and targets.pending == 5


def test_a_signed_fetch_reply_binds_the_request_and_its_nonce():
    request = FetchRequest('best', nonce='0123abcd')
    reply = FetchReply(3, 'ab' * 32, 'run-a', 1234, 9)
    signed = fetch_reply_to_srv(reply, key=KEY, namespace='/r', request=request)
    assert fetch_reply_from_srv(signed, key=KEY, namespace='/r', request=request) == reply
    # A keyless process answering first: unsigned, refused.
    with pytest.raises(AuthError, match='not signed'):
        fetch_reply_from_srv(fetch_reply_to_srv(FetchReply(3, 'ab' * 32, 'run-a', 1234, 10 ** 15)),
                             key=KEY, namespace='/r', request=request)
    # A genuine answer captured earlier, for another request (nonce), or edited: refused.
    for other, edited in ((FetchRequest('best', nonce='ffff'), None),
                          (request, {'next_checkpoint_id': 10 ** 15})):
        response = fetch_reply_to_srv(reply, key=KEY, namespace='/r', request=request)
        if edited:
            document = json.loads(response.result.reason)
            document.update(edited)
            response.result.reason = json.dumps(document)
        with pytest.raises(AuthError, match='bad hmac'):
            fetch_reply_from_srv(response, key=KEY, namespace='/r', request=other)
    # With a key, a refusal is not signed either: not believed (the trainer asks again).
    with pytest.raises(AuthError, match='refused'):
        fetch_reply_from_srv(fetch_reply_to_srv(None, 'no weights'), key=KEY, namespace='/r',
                             request=request)
    # The nonce travels in the signed request; it is not part of what is asked.
    srv = fetch_request_to_srv(request, key=KEY, namespace='/r')
    read = fetch_request_from_srv(srv, key=KEY, namespace='/r')
    assert read == FetchRequest('best') and read.nonce == '0123abcd'


# -- 3. the decision row is durable before its plan ---------------------------------------------

def test_the_decision_row_is_queued_before_the_journal_line_of_its_plan(inprocess_supervisor,
                                                                        tmp_path):
    node = inprocess_supervisor('/order', test='mean', store_dir=str(tmp_path / 'store'))
    node._reverts._ready.add('/order')
    node._reverts._clients['/order'].call_async = lambda request: Future()
    queued = []
    submit = node._writer._submit

    def recording(job, urgent=False):
        queued.append((job[1].name, job[2]))
        return submit(job, urgent)

    node._writer._submit = recording
    for i, base in enumerate((0, 10, 20, -1000)):
        node._evaluation_callback('/order')(evaluation_to_msg(ev(i, base, run_id='run-a')))
    node._writer.flush()
    rows = [n for n, (name, _) in enumerate(queued)
            if name == DECISIONS and b',true,' in bytes(_)]
    plans = [n for n, (name, data) in enumerate(queued)
             if name == JOURNAL and json.loads(data)['state']['plan'] is not None]
    assert rows and plans and rows[0] < plans[0], queued
    decisions = read_decisions(tmp_path / 'store' / DECISIONS)
    assert [d.revert for d in decisions] == [False, False, False, True]


def test_a_plan_line_is_written_only_after_what_was_queued_before_it_is_fsynced(tmp_path,
                                                                                monkeypatch):
    journal, csv = tmp_path / JOURNAL, tmp_path / DECISIONS
    synced = []
    real_fsync = os.fsync

    def fsync(fd):
        path = os.readlink(f'/proc/self/fd/{fd}')
        real_fsync(fd)
        # What the journal holds at the moment the decision row is made durable.
        synced.append((os.path.basename(path),
                       journal.read_bytes() if journal.exists() else b''))

    monkeypatch.setattr(os, 'fsync', fsync)
    writer = Writer(threaded=False)
    writer._thread = object()  # queue without running, to write one batch below
    writer._idle = False
    writer.append(journal, b'{"earlier line"}\n')
    writer.append(csv, b'the decision row\n')
    writer.append(journal, b'{"the plan"}\n', urgent=True)
    writer._thread = None
    writer._run_batch()
    row_synced = [held for name, held in synced if name == DECISIONS]
    assert row_synced and b'the plan' not in row_synced[0], synced
    assert journal.read_bytes().endswith(b'{"the plan"}\n')


def test_decision_log_and_supervision_share_the_order_on_one_writer(tmp_path):
    # The pure path: the callback queues the row; the plan's line comes after it.
    writer = Writer(threaded=False)
    log = DecisionLog(tmp_path, writer)
    store = HistoryStore(tmp_path / 'store')
    supervision = Supervision('/r', store=store, writer=writer)
    seen = []

    def durable():
        # After every batch: a plan on disk has its decision row on disk.
        state = None
        path = store.namespace_dir('/r') / JOURNAL
        for line in path.read_bytes().splitlines() if path.exists() else ():
            state = json.loads(line)['state']
        if state and state['plan']:
            rows = read_decisions(tmp_path / DECISIONS)
            seen.append(any(r.revert and r.checkpoint == state['plan']['trigger_id']
                            for r in rows))

    writer.on_durable = durable

    def record(decision):
        from ctrlz_msgs_py.records import DecisionRecord
        log.append(DecisionRecord(namespace='/r', checkpoint=decision.checkpoint_id,
                                  revert=decision.revert, target=decision.target_id,
                                  argmin=decision.argmin_id, min_rho=decision.min_rho,
                                  compared=decision.compared, test=decision.test,
                                  threshold=decision.threshold,
                                  mean=float(decision.current_mean), returns=20,
                                  reason=decision.reason[:400], run_id='', stamp=0.0))

    for i, base in enumerate((0, 10, 20, -1000)):
        supervision.on_evaluation(ev(i, base), record_decision=record)
    assert seen and all(seen), seen


# -- 6. the smaller findings --------------------------------------------------------------------

def test_best_k_never_decides_a_revert_to_a_checkpoint_it_evicts_in_the_same_step():
    s = Supervision('/r', SupervisorConfig(history='best_k', k=2))
    s.on_evaluation(Evaluation(0, (0.0,) * 20))
    # Mostly 10 with one disaster: the lowest mean, yet the current evaluation (all 5) beats
    # it in only 1 of 20 pairs, so it is the argmin of rho, and best_k evicts it right away.
    s.on_evaluation(Evaluation(1, (10.0,) * 19 + (-1000.0,)))
    decision = s.on_evaluation(Evaluation(2, (5.0,) * 20))
    assert s.history.ids() == [0, 2]
    assert not decision.revert and decision.target_id is None and s.plan is None
    assert decision.compared == 1 and decision.argmin_id == 0


def test_a_restart_logs_no_blob_without_evaluation_for_journaled_checkpoints(tmp_path):
    import logging
    first = Supervision('/r', store=HistoryStore(tmp_path))
    for i in range(3):
        first.on_checkpoint(i, tiny_checkpoint(i))
        first.on_evaluation(ev(i, 10 * i))
    first.writer.flush()
    warnings = []

    class Capture(logging.Handler):
        def emit(self, record):
            warnings.append(record.getMessage())

    logger = logging.getLogger('test.round2.load')
    logger.addHandler(Capture())
    again = Supervision('/r', store=HistoryStore(tmp_path), logger=logger)
    assert again.history.ids() == [0, 1, 2] and all(again.has_weights(i) for i in range(3))
    assert not [w for w in warnings if 'blob but no evaluation' in w], warnings
    # A blob that really has no evaluation is still reported.
    path = HistoryStore(tmp_path).checkpoint_path('/r', 7)
    path.write_bytes(tiny_checkpoint(7))
    warnings.clear()
    Supervision('/r', store=HistoryStore(tmp_path), logger=logger)
    assert [w for w in warnings if 'checkpoint 7 has a blob but no evaluation' in w]


def test_a_forged_first_id_of_1e18_shows_a_bounded_missed_count():
    s = Supervision('/r', SupervisorConfig(max_id_step=1000))
    s.on_evaluation(ev(10 ** 18, 0))
    assert s.missed_evaluations <= 1000


def test_layout_sizes_and_strides_are_checked():
    from ctrlz_msgs_py.convert import checkpoint_from_msg, evaluation_from_msg
    msg = evaluation_to_msg(ev(1, 0, n=3))
    assert evaluation_from_msg(msg).checkpoint_id == 1
    for dim, field, value in ((0, 'size', 4), (0, 'stride', 0), (None, 'size', 2)):
        bad = evaluation_to_msg(ev(1, 0, n=3, run_id='r'))
        bad.layout.dim[dim if dim is not None else 1].__setattr__(field, value)
        with pytest.raises(ContractError, match='size'):
            evaluation_from_msg(bad)
    blob = tiny_checkpoint(1)
    bad = checkpoint_to_msg(1, blob)
    bad.layout.dim[0].size = 1
    with pytest.raises(ContractError, match='size'):
        checkpoint_from_msg(bad)


def test_a_lone_surrogate_tensor_name_is_refused_with_a_clear_reason():
    import struct
    from ctrlz_msgs_py.codec import CheckpointError, verify_checkpoint
    blob = tiny_checkpoint(1)
    (length,) = struct.unpack('<Q', blob[:8])
    header = blob[8:8 + length].replace(b'"actor.weight"', b'"\\ud800"')
    forged = struct.pack('<Q', len(header)) + header + blob[8 + length:]
    with pytest.raises(CheckpointError, match='lone surrogate'):
        verify_checkpoint(forged)


# -- 5. bounded cost per message ----------------------------------------------------------------

def test_the_node_parses_a_checkpoint_header_once_even_when_it_drops_it(inprocess_supervisor,
                                                                        monkeypatch):
    import ctrlz_msgs_py.codec as codec
    node = inprocess_supervisor('/parse')
    calls = []
    real = codec._read_header
    monkeypatch.setattr(codec, '_read_header', lambda data: calls.append(1) or real(data))
    good = tiny_checkpoint(0, run_id='run-a')
    node._on_checkpoint('/parse', checkpoint_to_msg(0, good))
    assert len(calls) == 1
    # A bad content hash: dropped by the run its metadata names, the header parsed once.
    runs = node._trainers['/parse']
    held = len(runs)
    bad = bytearray(tiny_checkpoint(1, run_id='run-a'))
    bad[-1] ^= 0xFF
    calls.clear()
    node._on_checkpoint('/parse', checkpoint_to_msg(1, bytes(bad)))
    assert len(calls) == 1
    assert runs.get('run-a', create=False).dropped == 1 and len(runs) == held
    # Garbage of a run not held opens no run (it is dropped by the current one).
    bad = bytearray(tiny_checkpoint(2, run_id='run-b'))
    bad[-1] ^= 0xFF
    node._on_checkpoint('/parse', checkpoint_to_msg(2, bytes(bad)))
    assert len(runs) == held and runs.get('run-b', create=False) is None


def test_header_size_and_tensor_count_are_bounded_before_the_header_is_parsed(monkeypatch):
    import struct
    import ctrlz_msgs_py.codec as codec
    from ctrlz_msgs_py.codec import CheckpointError, MAX_HEADER_BYTES, MAX_TENSORS
    assert MAX_HEADER_BYTES <= 1024 * 1024 and MAX_TENSORS <= 4096
    parsed = []
    monkeypatch.setattr(codec.json, 'loads', lambda *a, **k: parsed.append(1) or {})
    entry = '"t{}":{{"dtype":"F32","shape":[0],"data_offsets":[0,0]}}'
    header = ('{' + ','.join(entry.format(i) for i in range(MAX_TENSORS + 1)) + '}').encode()
    with pytest.raises(CheckpointError, match=f'at most {MAX_TENSORS}'):
        codec.verify_checkpoint(struct.pack('<Q', len(header)) + header)
    big = b'{"__metadata__":{"x":"' + b'a' * MAX_HEADER_BYTES + b'"}}'
    with pytest.raises(CheckpointError, match='at most'):
        codec.verify_checkpoint(struct.pack('<Q', len(big)) + big)
    assert parsed == []


# -- 4. without a key, one process's forgery stays bounded --------------------------------------

def test_new_run_ids_cannot_evict_a_run_that_is_still_active(inprocess_supervisor):
    node = inprocess_supervisor('/runs', max_runs=4)
    callback = node._evaluation_callback('/runs')
    for i in range(3):
        callback(evaluation_to_msg(ev(i, 10 * i, run_id='real')))
    for n in range(1, 5):  # four forged runs, one evaluation each
        callback(evaluation_to_msg(ev(0, -1000, run_id=f'forged-{n}')))
    runs = node._trainers['/runs']
    real = runs.get('real', create=False)
    assert real is not None and real.history.ids() == [0, 1, 2]
    assert len(runs) == 4 and runs.get('forged-4', create=False) is None
    assert 'forged-4 refused' in runs.current.last_problem
    # The real trainer goes on, and is current again.
    callback(evaluation_to_msg(ev(3, 30, run_id='real')))
    assert runs.current is real and real.history.ids() == [0, 1, 2, 3]


def test_an_idle_run_still_gives_way_to_a_new_one():
    from ctrlz_ros.core.trainer_runs import TrainerRuns
    runs = TrainerRuns('/r', lambda run, st: Supervision('/r', run_id=run), max_runs=2)
    for i in range(3):  # stamps long past: idle
        runs.get('old', now=0.0).on_evaluation(ev(i, i, run_id='old'), stamp=0.0)
    runs.activate('old')
    runs.get('newer', now=5000.0).on_evaluation(ev(0, 0, run_id='newer'), stamp=5000.0)
    runs.activate('newer')
    runs.get('newest', now=5001.0)  # 'old' is idle (stale): it goes
    assert runs.get('old', create=False) is None and len(runs) == 2


def test_one_forged_id_ahead_blocks_the_genuine_stream_for_at_most_two_evaluations(tmp_path):
    from ctrlz_ros.core.supervision import Dropped, RETRACT_AFTER
    s = Supervision('/r', SupervisorConfig(max_id_step=1000), store=HistoryStore(tmp_path))
    for i in range(11):
        s.on_evaluation(ev(i, i))
    s.on_evaluation(ev(1010, -1000))  # the largest step allowed
    dropped = 0
    for cid in range(11, 11 + RETRACT_AFTER + 2):
        try:
            s.on_evaluation(ev(cid, cid))
        except Dropped:
            dropped += 1
    assert dropped == RETRACT_AFTER - 1 == 2
    assert 1010 not in s.history and s.history.last_id == 10 + RETRACT_AFTER + 2
    assert s.missed_evaluations == RETRACT_AFTER - 1
    s.writer.flush()
    again = Supervision('/r', store=HistoryStore(tmp_path))
    assert again.history.ids() == s.history.ids() and again.evaluations == s.evaluations
    # Out-of-order ids below the jump that do not continue the stream retract nothing.
    t = Supervision('/r', SupervisorConfig(max_id_step=1000))
    for i in range(5):
        t.on_evaluation(ev(i, i))
    t.on_evaluation(ev(6, 6))  # one lost on the way: a real gap
    for cid in (5, 5, 4):
        with pytest.raises(Dropped):
            t.on_evaluation(ev(cid, -cid))
    assert 6 in t.history
