"""Integration: a SIGKILLed trainer restarted with resume:=true continues from the supervisor's
stored checkpoint (same run, ids continuing), and a revert target it does not hold is fetched
from the supervisor instead of refused. Real processes over DDS, a supervisor with a store."""

import re
import signal

from ctrlz_msgs_py import names
from ctrlz_msgs_py.codec import decode_checkpoint
from ctrlz_msgs_py.convert import revert_request_to_srv
from ctrlz_msgs_py.records import RevertRequest
from ctrlz_ros.core.store import HistoryStore
from experiments.launch import node_argv
import numpy as np
from rcl_interfaces.srv import SetParametersAtomically

from conftest import wait_for
from standin import DiagnosticsListener
from test_supervisor_ros import start, until_status
from test_trainer_ros import call, params, Recorder, SMALL


#: The trainer's line for each checkpoint and evaluation it published.
PUBLISHED = re.compile(r'checkpoint (\d+) at step \d+: evaluation mean')
RESUMED = re.compile(r'resumed run (\S+) from checkpoint (\d+) at step (\d+) \(restored state '
                     r'sha256 ([0-9a-f]{64}) verified\); next checkpoint id (\d+)')


def test_a_killed_trainer_resumes_from_the_supervisor_and_fetches_an_evicted_target(
        processes, ros_context, tmp_path):
    domain = ros_context.domain_id
    store_dir = tmp_path / 'store'
    # threshold 0 judges every evaluation and never reverts: the history only grows.
    sup = start(processes, domain, 'trainers:=["/r"]', 'threshold:=0.0',
                f'store_dir:={store_dir}')
    trainer_args = (*SMALL, 'total_steps:=1000000', 'seed:=5')
    first = processes(node_argv('agent_node', 'trainer', '-r', '__ns:=/r', *params(
        *trainer_args, 'wait_for_supervisor_s:=60')), domain, name='trainer')
    node = ros_context.node('observer')
    recorder = Recorder(node, '/r')
    diag = DiagnosticsListener(node)
    until_status(diag, '/r', lambda s: s.evaluations >= 4, sup, timeout=180,
                 what='4 evaluations at the supervisor')
    first.stop(sig=signal.SIGKILL)  # mid-run, no chance to clean up
    # Everything the trainer sent has arrived: here, an evaluation of every checkpoint its log
    # says it published, and at the supervisor, as many evaluations as here.
    published = {int(cid) for cid in PUBLISHED.findall(first.output())}

    def caught_up(status):
        with recorder.lock:
            seen = [e.checkpoint_id for e in recorder.evaluations]
        return published <= set(seen) and status.evaluations == len(seen)

    before = until_status(diag, '/r', caught_up, sup, timeout=60,
                          what='the supervisor caught up')
    with recorder.lock:
        evaluations = list(recorder.evaluations)
        shas = {cid: c.meta.sha256 for cid, c in recorder.checkpoints.items()}
    run_id = evaluations[0].run_id
    assert run_id and all(e.run_id == run_id for e in evaluations)

    second = processes(node_argv('agent_node', 'trainer', '-r', '__ns:=/r', *params(
        *trainer_args, 'resume:=true', 'max_local_checkpoints:=2')), domain, name='resumed')
    match = wait_for(lambda: RESUMED.search(second.output()), 120, 'the resume', proc=second)
    resumed_run, cid, step, restored_sha, next_id = match.groups()
    cid, next_id = int(cid), int(next_id)
    # The best as the supervisor ranks it: highest mean, the newest among equals, of the
    # checkpoints whose weights it holds. Under load the first checkpoints can leave their
    # transient-local window (depth 4) before the supervisor matches (the trainer's wait ends
    # at the first matched subscriber, which may be this observer), so it holds only their
    # evaluations. Its store is complete by now: the resume was served from it.
    store = HistoryStore(store_dir).for_run(run_id)
    stored_ids = {e.checkpoint_id for e in evaluations
                  if store.checkpoint_path('/r', e.checkpoint_id).exists()}
    best = max((e for e in evaluations if e.checkpoint_id in stored_ids),
               key=lambda e: (np.mean(e.returns), e.checkpoint_id)).checkpoint_id
    assert (resumed_run, cid) == (run_id, best)
    # The restored state hashes to the stored checkpoint's sha256, which is the one the killed
    # trainer published (where the observer saw it: it may have matched late).
    stored = decode_checkpoint(HistoryStore(store_dir).for_run(run_id)
                               .checkpoint_path('/r', cid).read_bytes())
    assert restored_sha == stored.meta.sha256 == shas.get(cid, stored.meta.sha256)
    assert int(step) == stored.meta.env_step
    # Ids continue past every id the supervisor saw, in the same run and history.
    assert next_id > max(e.checkpoint_id for e in evaluations)
    # The checkpoint and its evaluation are two topics: either may arrive first. The observer
    # may match the resumed trainer after its first checkpoints left their transient-local
    # window (depth 4; CI saw it), so the checkpoint is read from the supervisor's store: the
    # supervisor served the resume, so it had matched before the trainer's first checkpoint.
    # (The evaluations' window is 4096 deep: the observer gets those however late it matches.)
    first_after = store.checkpoint_path('/r', next_id)
    wait_for(lambda: any(e.checkpoint_id == next_id for e in recorder.evaluations)
             and first_after.exists(), 180,
             'the first evaluation (and its checkpoint) after the resume', proc=second)
    after = [e for e in recorder.evaluations if e.checkpoint_id >= next_id]
    assert after[0].checkpoint_id == next_id and after[0].run_id == run_id
    assert decode_checkpoint(first_after.read_bytes()).meta.env_step > int(step)
    status = until_status(diag, '/r', lambda s: s.evaluations > before.evaluations, sup)
    # One history, not a new run: every evaluation since joined the checkpoints before.
    assert status.checkpoints - before.checkpoints == status.evaluations - before.evaluations
    assert dict(status.extra)['run_id'] == run_id
    assert HistoryStore(store_dir).runs('/r') == [run_id]
    assert dict(status.extra)['checkpoints_sent'] == '1'  # the resume's

    # A revert to a checkpoint the resumed trainer never held (from before the kill, not the
    # one it resumed from) is fetched from the supervisor, then accepted and restored.
    # One whose weights the supervisor stored: on a fast machine it may have matched the
    # trainer after the first checkpoints left their transient-local window (depth 4), and
    # holds their evaluations only. Its sha256 from the store, for the same reason.
    target = min(e.checkpoint_id for e in evaluations if e.checkpoint_id != cid
                 and e.checkpoint_id in stored_ids)
    target_sha = decode_checkpoint(store.checkpoint_path('/r', target).read_bytes()).meta.sha256
    assert shas.get(target, target_sha) == target_sha
    client = node.create_client(SetParametersAtomically, names.revert_service('/r'))
    request = revert_request_to_srv(RevertRequest(target, reason='test: an evicted target',
                                                  sha256=target_sha))
    first_answer = call(client, request)
    assert not first_answer.successful and 'fetching it from the supervisor' in \
        first_answer.reason, first_answer
    accepted = wait_for(lambda: (r := call(client, request)).successful and r, 60,
                        'the revert accepted once fetched', interval=0.5, proc=second)
    assert f'revert to checkpoint {target} scheduled' in accepted.reason
    applied = wait_for(lambda: re.search(
        rf'revert applied: checkpoint {target} restored.*sha256 ([0-9a-f]+)', second.output()),
        120, 'the fetched revert applied', proc=second)
    assert target_sha.startswith(applied.group(1))
    assert f'checkpoint {target} fetched from the supervisor' in second.output()
    assert 'sent checkpoint' in sup.output() and sup.alive() and second.alive()
    until_status(diag, '/r', lambda s: dict(s.extra)['checkpoints_sent'] == '2', sup,
                 what='the second checkpoint sent counted')


def test_resume_without_a_stored_checkpoint_exits_1_with_a_reason(processes, ros_context):
    sup = start(processes, ros_context.domain_id, 'trainers:=["/empty"]')
    diag = DiagnosticsListener(ros_context.node('observer'))
    trainer = processes(node_argv('agent_node', 'trainer', '-r', '__ns:=/empty', *params(
        *SMALL, 'resume:=true', 'resume_timeout_s:=20')), ros_context.domain_id, name='trainer')
    wait_for(lambda: trainer.poll() is not None, 90, 'the trainer to exit')
    assert trainer.poll() == 1
    assert 'cannot resume: the supervisor refused: no' in trainer.output(), trainer.output()
    status = until_status(diag, '/empty', lambda s: int(dict(s.extra)['fetches_refused']) >= 1,
                          sup, what='the refused fetch counted')
    assert dict(status.extra)['checkpoints_sent'] == '0'
    assert sup.alive()
