"""Integration: the real trainer node beside the real supervisor, over DDS."""

import csv
import json
import re
import threading
import time

from ctrlz_msgs_py import names
from ctrlz_msgs_py.codec import decode_checkpoint
from ctrlz_msgs_py.convert import (
    checkpoint_from_msg, evaluation_from_msg, revert_request_to_srv, revert_result_from_srv,
)
from ctrlz_msgs_py.qos import CHECKPOINT_QOS, DECISION_QOS, EVALUATION_QOS
from ctrlz_msgs_py.records import RevertRequest
from experiments.launch import node_argv
from diagnostic_msgs.msg import DiagnosticStatus
from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue
from rcl_interfaces.srv import SetParametersAtomically
from std_msgs.msg import Float64MultiArray, UInt8MultiArray

from conftest import call_until_answered, wait_for
from standin import DiagnosticsListener


SMALL = ('env:=InvertedPendulum-v5', 'algo:=td3', 'hidden:=[32, 32]', 'start_steps:=100',
         'train_episodes:=3', 'eval_episodes:=2', 'batch_size:=32', 'progress_period_s:=1.0')


def params(*values):
    out = []
    for v in values:
        out += ['-p', v]
    return out


class Recorder:
    """Records what the trainer publishes."""

    def __init__(self, node, ns):
        self.evaluations, self.checkpoints = [], {}
        self.lock = threading.Lock()
        node.create_subscription(Float64MultiArray, names.evaluation_topic(ns),
                                 self._on_evaluation, EVALUATION_QOS)
        node.create_subscription(UInt8MultiArray, names.checkpoint_topic(ns),
                                 self._on_checkpoint, CHECKPOINT_QOS)

    def _on_evaluation(self, msg):
        with self.lock:
            self.evaluations.append(evaluation_from_msg(msg))

    def _on_checkpoint(self, msg):
        cid, blob = checkpoint_from_msg(msg)
        with self.lock:
            self.checkpoints[cid] = decode_checkpoint(blob)


def call(client, request, timeout=60.0):
    # Every request here is a refusal or a revert to one checkpoint, whose second copy the
    # trainer answers "already scheduled" or "already restored": sending it again changes
    # nothing.
    future = call_until_answered(client, request, timeout, 'a revert response')
    return revert_result_from_srv(future.result())


def test_trainer_publishes_serves_bitwise_revert_and_refuses_garbage(processes, ros_context,
                                                                     tmp_path):
    domain = ros_context.domain_id
    sup = processes(node_argv('ctrlz_ros', 'supervisor',
                             *params('trainers:=["/t1"]', 'threshold:=0.0',
                                     'diagnostics_period_s:=0.2')), domain, name='supervisor')
    out = tmp_path / 'run'
    trainer = processes(node_argv('agent_node', 'trainer', '-r', '__ns:=/t1',
                                 *params(*SMALL, 'total_steps:=1000000', 'seed:=3',
                                         f'output_dir:={out}')), domain, name='trainer')
    node = ros_context.node('observer')
    recorder = Recorder(node, '/t1')
    diag = DiagnosticsListener(node)
    client = node.create_client(SetParametersAtomically, names.revert_service('/t1'))

    # Evaluations and checkpoints arrive, here and at the supervisor.
    wait_for(lambda: len(recorder.checkpoints) >= 2 and len(recorder.evaluations) >= 2, 120,
             'two evaluations and checkpoints', proc=trainer)
    wait_for(lambda: (s := diag.get('/t1')) is not None and s.checkpoints >= 2
             and int(dict(s.extra)['weights']) >= 2, 60, 'the supervisor history', proc=sup)
    # Transient-local QoS replays only the latest checkpoints to a late subscriber, so the
    # earliest one this observer holds is not always 0.
    with recorder.lock:
        cid = min(recorder.checkpoints)
        ckpt = recorder.checkpoints[cid]
        first = recorder.evaluations[0]
    assert len(first.returns) == 2
    assert ckpt.meta.algorithm == 'td3' and ckpt.meta.checkpoint_id == cid
    assert json.loads(ckpt.meta.extra['config'])['hidden'] == [32, 32]
    assert any(name.startswith('actor_target') for name in ckpt.tensors)
    assert any('optimizer' in name for name in ckpt.tensors)

    # Garbage requests are refused with a reason; training goes on.
    wait_for(client.service_is_ready, 30, 'the revert service', proc=trainer)
    unknown = call(client, revert_request_to_srv(RevertRequest(999_999, 'test')))
    assert not unknown.successful and 'unknown checkpoint 999999' in unknown.reason
    wrong_sha = call(client, revert_request_to_srv(RevertRequest(cid, 'test', 0.0, 'f' * 64)))
    assert not wrong_sha.successful and 'sha256' in wrong_sha.reason
    bad = SetParametersAtomically.Request(parameters=[Parameter(
        name='checkpoint_id', value=ParameterValue(type=ParameterType.PARAMETER_STRING,
                                                   string_value='zero'))])
    refused = call(client, bad)
    assert not refused.successful and 'checkpoint_id' in refused.reason
    seen = len(recorder.evaluations)
    wait_for(lambda: len(recorder.evaluations) > seen, 120, 'training to go on', proc=trainer)

    # A revert restores checkpoint cid bitwise (the trainer verifies the restored state's hash
    # against the checkpoint's and logs it) at an episode boundary.
    target = ckpt.meta.sha256
    accepted = call(client, revert_request_to_srv(RevertRequest(cid, 'test', 0.0, target)))
    assert accepted.successful, accepted.reason
    line = wait_for(lambda: re.search(rf'revert applied: checkpoint {cid} restored.*sha256 (\w+)',
                                      trainer.output()), 120, 'the revert applied',
                    proc=trainer)
    assert target.startswith(line.group(1))
    wait_for(lambda: any(row['reverted'] == '1' for row in
                         csv.DictReader(open(out / 'episodes.csv'))), 60, 'the CSV revert flag',
             proc=trainer)
    assert sup.alive()
    assert trainer.stop() == 0  # Ctrl-C: clean exit
    rows = list(csv.DictReader(open(out / 'episodes.csv')))
    flagged = [r for r in rows if r['reverted'] == '1']
    assert flagged and flagged[0]['phase'] == 'train' and flagged[0]['checkpoint'] == str(cid)
    assert 'Traceback' not in trainer.output() + sup.output()


def test_trainer_stops_at_its_budget_and_exits_zero(processes, domain_id, tmp_path):
    out = tmp_path / 'run'
    trainer = processes(node_argv('agent_node', 'trainer',
                                 *params(*SMALL, 'total_steps:=400', 'ctrlz:=false',
                                         f'output_dir:={out}')), domain_id, name='trainer')
    trainer.proc.wait(120)
    assert trainer.proc.returncode == 0, trainer.output()
    rows = list(csv.DictReader(open(out / 'episodes.csv')))
    assert rows and all(r['phase'] == 'train' for r in rows)  # baseline: no evaluations
    assert int(rows[-1]['env_step']) <= 400
    assert 'budget of 400 steps reached' in trainer.output()
    assert re.search(r'step \d+/400 .* steps/s .* last return .* reverts 0', trainer.output())


def test_trainer_preset_paper_sets_defaults_and_explicit_values_win(processes, domain_id,
                                                                    tmp_path):
    out = tmp_path / 'run'
    trainer = processes(node_argv('agent_node', 'trainer', *params(
        'preset:=paper', 'eval_episodes:=2', 'hidden:=[32, 32]', 'total_steps:=200',
        'ctrlz:=false', f'output_dir:={out}')), domain_id, name='trainer')
    trainer.proc.wait(120)
    assert trainer.proc.returncode == 0, trainer.output()
    config = json.loads((out / 'config.json').read_text())['config']
    assert (config['preset'], config['train_episodes'], config['eval_episodes'],
            config['eval_actions']) == ('paper', 30, 2, 'explore')
    assert 'preset paper in force: set train_episodes=30' in trainer.output()
    assert 'kept: eval_episodes=2' in trainer.output()


def test_trainer_refuses_a_bad_parameter(processes, domain_id):
    trainer = processes(node_argv('agent_node', 'trainer', *params('algo:=ppo')), domain_id,
                        name='trainer')
    trainer.proc.wait(60)
    assert trainer.proc.returncode != 0
    assert "algo must be one of" in trainer.output()


def test_trainer_waits_for_a_supervisor_before_its_first_step(processes, ros_context, tmp_path):
    # wait_for_supervisor_s: no step until the evaluation and checkpoint topics are matched and
    # (await_decision_s > 0 by default) a decision publisher is: a listener alone is not enough.
    out = tmp_path / 'run'
    trainer = processes(node_argv('agent_node', 'trainer', '-r', '__ns:=/w', *params(
        *SMALL, 'total_steps:=1000000', 'wait_for_supervisor_s:=120', f'output_dir:={out}')),
        ros_context.domain_id, name='trainer')
    wait_for(lambda: 'waiting up to 120 s for a supervisor to subscribe' in trainer.output(),
             120, 'the wait announced', proc=trainer)
    time.sleep(2.0)  # a window, not a wait: ~1,000 steps' worth, none taken while nobody listens
    assert not (out / 'episodes.csv').exists() or len(
        list(csv.DictReader(open(out / 'episodes.csv')))) == 0, trainer.output()
    listener = ros_context.node('listener')
    recorder = Recorder(listener, '/w')
    wait_for(lambda: all(s.get_publisher_count() > 0 for s in listener.subscriptions), 60,
             "the listener matched with the trainer's topics", proc=trainer)
    # Still waiting, for a decision publisher (the trainer's side of the match follows within
    # ~0.1 s here).
    time.sleep(2.0)  # a window in which the wait must not end, not a wait for a state
    assert 'a supervisor subscribed' not in trainer.output(), trainer.output()
    listener.create_publisher(DiagnosticStatus, names.decision_topic('/w'), DECISION_QOS)
    wait_for(lambda: re.search(r'a supervisor subscribed after [\d.]+ s: training',
                               trainer.output()), 60, 'the wait ended', proc=trainer)
    # Subscribed before the first step: the very first evaluation arrives (its history holds
    # 4,096). Checkpoint 0 is not asserted: the trainer sees the match on its side, and under
    # load this reader can match the writer seconds later, by when the checkpoints' 4-deep
    # history has moved on (seen in 1 of 3 runs here).
    wait_for(lambda: recorder.evaluations and recorder.checkpoints, 120,
             'the first evaluation and a checkpoint', proc=trainer)
    assert recorder.evaluations[0].checkpoint_id == 0


def test_a_trainer_that_finished_its_budget_is_shown_finished_not_gone(processes, ros_context):
    # The trainer says so on <ns>/ctrlz/finished before it leaves; without that word, a trainer
    # gone from the graph stays WARN ("the trainer left the graph") for ever.
    from ctrlz_msgs_py.records import LEVEL_OK
    from test_supervisor_ros import start, until_status
    domain = ros_context.domain_id
    sup = start(processes, domain, 'trainers:=["/fin"]')
    statuses = []
    diag = DiagnosticsListener(ros_context.node('fin_diag'), on_status=lambda s, entry: (
        s.namespace == '/fin' and statuses.append(s)))
    trainer = processes(node_argv('agent_node', 'trainer', '-r', '__ns:=/fin', *params(
        *SMALL, 'total_steps:=1000')), domain, name='trainer')
    trainer.proc.wait(240)
    assert trainer.proc.returncode == 0, trainer.output()
    until_status(diag, '/fin', lambda s: s.checkpoints >= 1, sup, what='checkpoints recorded')
    left = len(statuses)
    # Diagnostics every 0.2 s: twenty more, seconds after the trainer's participant left.
    wait_for(lambda: len(statuses) >= left + 20, 60, 'statuses after the trainer left', proc=sup)
    for status in statuses[left + 10:]:
        assert status.level == LEVEL_OK, status
        assert status.message.startswith('finished: budget of 1000 steps reached'), status
    assert 'finished: budget of 1000 steps reached' in sup.output()
