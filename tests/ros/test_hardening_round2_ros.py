"""Hardening, round 2 (issue 24), against real processes over DDS: a resumed trainer gets the
supervisor's own revert to a target outside its local window; a captured signed revert request
is refused by a restarted trainer (a new run); a keyless fake fetch server answering first does
not decide a signed resume."""

import json
import os
import re
import signal
import threading

from ctrlz_msgs_py import names
from ctrlz_msgs_py.codec import decode_checkpoint_meta
from ctrlz_msgs_py.convert import (revert_request_from_srv, revert_result_from_srv,
                                   revert_result_to_srv)
from ctrlz_msgs_py.records import RevertResult
from ctrlz_ros.core.journal import load_scope
from ctrlz_ros.core.store import HistoryStore
from experiments.launch import node_argv
from rcl_interfaces.msg import SetParametersResult
from rcl_interfaces.srv import SetParametersAtomically

from conftest import call_until_answered, wait_for
from standin import DiagnosticsListener
from test_resume_ros import RESUMED
from test_supervisor_ros import start, until_status
from test_trainer_ros import params, SMALL


#: The mean test at 0.6 reverts every evaluation that is not strictly above every earlier one
#: (rho is 0, 0.5 or 1): a real trainer's run gets reverts soon and often.
REVERTING = ('test:=mean', 'threshold:=0.6')
TRAINER = (*SMALL, 'total_steps:=1000000')


def trainer(processes, domain, *extra, name='trainer'):
    return processes(node_argv('agent_node', 'trainer', '-r', '__ns:=/r', *params(
        *TRAINER, *extra)), domain, name=name)


def test_a_resumed_trainer_fetches_and_applies_the_supervisors_own_revert(processes, ros_context,
                                                                          tmp_path):
    domain = ros_context.domain_id
    store_dir = tmp_path / 'store'
    sup = start(processes, domain, 'trainers:=["/r"]', *REVERTING, f'store_dir:={store_dir}')
    first = trainer(processes, domain, 'seed:=7', 'wait_for_supervisor_s:=60')
    diag = DiagnosticsListener(ros_context.node('observer'))
    until_status(diag, '/r', lambda s: s.evaluations >= 3, sup, timeout=180,
                 what='3 evaluations at the supervisor')
    first.stop(sig=signal.SIGKILL)
    # One local checkpoint: after its first new evaluation the resumed trainer holds only
    # that one, so every revert target (an earlier checkpoint) has left its window.
    second = trainer(processes, domain, 'seed:=7', 'resume:=true', 'max_local_checkpoints:=1',
                     name='resumed')
    match = wait_for(lambda: RESUMED.search(second.output()), 120, 'the resume', proc=second)
    run_id, next_id = match.group(1), int(match.group(5))
    # No request built here: the supervisor's own, decided on an evaluation after the resume.
    # A later evaluation may move the supervisor's plan to another target before the first
    # one fetched is asked for again, so any target fetched and then applied will do.
    fetched = r'checkpoint (\d+) fetched from the supervisor'

    def applied_fetched():
        log = second.output()
        targets = {int(t) for t in re.findall(fetched, log)}
        return next((m for m in re.finditer(
            r'revert applied: checkpoint (\d+) restored.*sha256 ([0-9a-f]+)', log)
            if int(m.group(1)) in targets), None)

    applied = wait_for(applied_fetched, 360, 'a revert to a fetched target applied',
                       proc=second)
    target = int(applied.group(1))
    stored = HistoryStore(store_dir).for_run(run_id).checkpoint_path('/r', target)
    assert decode_checkpoint_meta(stored.read_bytes()).sha256.startswith(applied.group(2))
    assert f'revert to checkpoint {target} refused: checkpoint {target} is not held here' \
        in second.output()
    assert target < next_id or re.search(rf'checkpoint {target} at step', second.output())
    assert 'giving up' not in sup.output() and sup.alive() and second.alive()
    until_status(diag, '/r', lambda s: s.reverts >= 1 and dict(s.extra)['run_id'] == run_id,
                 sup, what='the revert counted in the resumed run')


def test_a_captured_signed_revert_request_is_refused_by_a_restarted_trainer(
        processes, ros_context, tmp_path):
    domain = ros_context.domain_id
    key = tmp_path / 'key'
    key.write_bytes(b'a shared secret of 32 bytes.....\n')
    sup = start(processes, domain, 'trainers:=["/r"]', *REVERTING, f'auth_key_file:={key}')
    # A keyless process serving <ns>/ctrlz/revert beside the trainer receives the
    # supervisor's genuine, signed requests.
    spy = ros_context.node('eavesdropper')
    captured, lock = [], threading.Lock()

    def overhear(request, response):
        with lock:
            captured.append(request)
        return revert_result_to_srv(RevertResult(False, 'overheard'), response)

    service = spy.create_service(SetParametersAtomically, names.revert_service('/r'), overhear)
    first = trainer(processes, domain, 'seed:=3', f'auth_key_file:={key}',
                    'wait_for_supervisor_s:=60')
    secret = key.read_bytes().strip()
    wait_for(lambda: captured, 240, 'a signed revert request overheard', proc=first)
    with lock:
        request = captured[0]
    genuine = revert_request_from_srv(request, key=secret, namespace='/r')
    assert genuine.run_id and genuine.trigger_id >= 0 and len(genuine.sha256) == 64
    first.stop(sig=signal.SIGKILL)
    spy.destroy_service(service)

    # Restarted without resume: a new run, whose ids start at 0 again; once it holds a
    # checkpoint of the same id, the captured request is replayed to it.
    second = trainer(processes, domain, 'seed:=4', f'auth_key_file:={key}', name='restarted')
    wait_for(lambda: f'checkpoint {genuine.checkpoint_id} at step' in second.output(), 240,
             'the restarted trainer at the same id', proc=second)
    assert f'(run {genuine.run_id})' not in second.output()
    client = spy.create_client(SetParametersAtomically, names.revert_service('/r'))
    # service_is_ready also counts the killed trainer's endpoint, which lingers until its DDS
    # lease ends, so a request can reach nobody. Ask until it answers: a refusal changes nothing.
    answer = revert_result_from_srv(call_until_answered(client, request, 90, 'a revert response',
                                                        proc=second).result())
    assert not answer.successful and f'is for run {genuine.run_id}' in answer.reason, answer
    wait_for(lambda: 'revert refused: the request is for run' in second.output(), 30,
             'the refusal logged', proc=second)
    assert sup.alive() and second.alive()


def test_a_keyless_fake_fetch_server_does_not_set_the_resumed_trainers_next_id(
        processes, ros_context, tmp_path):
    domain = ros_context.domain_id
    key = tmp_path / 'key'
    key.write_bytes(b'yet another secret, 32 bytes....\n')
    store_dir = tmp_path / 'store'
    sup = start(processes, domain, 'trainers:=["/r"]', 'threshold:=0.0',
                f'store_dir:={store_dir}', f'auth_key_file:={key}')
    first = trainer(processes, domain, 'seed:=5', f'auth_key_file:={key}',
                    'wait_for_supervisor_s:=60')
    diag = DiagnosticsListener(ros_context.node('observer'))
    until_status(diag, '/r', lambda s: s.evaluations >= 3, sup, timeout=180)
    first.stop(sig=signal.SIGKILL)
    status = until_status(diag, '/r', lambda s: dict(s.extra)['pending_writes'] == '0', sup)
    run_id = dict(status.extra)['run_id']
    # The fake names what the genuine reply names (checkpoint ids and sha256 are on the
    # unencrypted checkpoint topic), so the genuine restore message would pair with it; only
    # the next id is forged, the one that switched supervision off.
    scoped = HistoryStore(store_dir).for_run(run_id)
    records, with_weights, _, _ = load_scope(scoped, '/r')
    best = max((r for r in records if r.checkpoint_id in with_weights),
               key=lambda r: (r.mean, r.checkpoint_id))
    blob = scoped.checkpoint_path('/r', best.checkpoint_id).read_bytes()
    forged = json.dumps({'checkpoint_id': best.checkpoint_id, 'run_id': run_id,
                         'sha256': decode_checkpoint_meta(blob).sha256, 'bytes': len(blob),
                         'next_checkpoint_id': 10 ** 15}, sort_keys=True)
    fake = ros_context.node('fake_supervisor')
    asked = []

    def answer(request, response):
        asked.append(request)
        response.result = SetParametersResult(successful=True, reason=forged)
        return response

    service = fake.create_service(SetParametersAtomically, names.fetch_service('/r'), answer)
    # The fake must be asked: a new trainer that discovered the supervisor first would get the
    # genuine answer before it knew of the fake. A stopped process answers no discovery, so
    # while the supervisor is stopped the resumed trainer can find only the fake.
    os.kill(sup.proc.pid, signal.SIGSTOP)
    try:
        second = trainer(processes, domain, 'seed:=5', f'auth_key_file:={key}',
                         'resume:=true', 'resume_timeout_s:=90', name='resumed')
        wait_for(lambda: asked and 'not believed' in second.output(), 90,
                 'the fake asked, and its answer not believed', proc=second)
        assert not RESUMED.search(second.output()), 'resumed on the fake\'s answer'
        fake.destroy_service(service)  # the genuine supervisor's answer gets through next
    finally:
        os.kill(sup.proc.pid, signal.SIGCONT)
    match = wait_for(lambda: RESUMED.search(second.output()), 120, 'the resume', proc=second)
    assert max(r.checkpoint_id for r in records) < int(match.group(5)) < 10 ** 6, match.group(0)
    assert str(10 ** 15) not in second.output()
    assert sup.alive() and second.alive()
