"""Hardening (issue 8) against the real supervisor process over loopback DDS."""

import json
import random
import signal
import struct
import threading
import time

from ctrlz_msgs_py.convert import checkpoint_label
from ctrlz_msgs_py.polling import poll
import pytest
from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue
from rcl_interfaces.srv import SetParameters
from std_msgs.msg import Float64MultiArray, MultiArrayDimension, UInt8MultiArray

from conftest import call_until_answered, wait_for
from standin import DiagnosticsListener, StandInTrainer, tiny_checkpoint
from test_supervisor_ros import feed, IMPROVING, start, start_supervised, until_status, weights



def raw_evaluation(cid, data, run='standin'):
    msg = Float64MultiArray()
    msg.layout.dim = [MultiArrayDimension(label=checkpoint_label(cid), size=len(data),
                                          stride=len(data)),
                      MultiArrayDimension(label=f'run/{run}', size=1, stride=1)]
    msg.data = [float(x) for x in data]
    return msg


def raw_checkpoint(cid, blob):
    msg = UInt8MultiArray()
    msg.layout.dim = [MultiArrayDimension(label=checkpoint_label(cid), size=len(blob),
                                          stride=len(blob))]
    msg.data = blob
    return msg


def _header_blob(header: bytes) -> bytes:
    return struct.pack('<Q', len(header)) + header


def killers():
    """The six messages that each killed the supervisor before issue 8."""
    blob = tiny_checkpoint(1)
    (length,) = struct.unpack('<Q', blob[:8])
    header = json.loads(blob[8:8 + length])
    header['__metadata__']['ctrlz.checkpoint_id'] = [1]
    listed = json.dumps(header).encode()
    offsets = json.dumps({'w': {'dtype': 'F32', 'shape': [1], 'data_offsets': [0, 1]}})
    return [
        ('evaluation', raw_evaluation(1, [0, 1.7e308, 1.7e308])),
        ('evaluation', raw_evaluation(1, [-1e308, 1e308])),
        ('evaluation', raw_evaluation(1, [1.7e308] * 4)),
        ('evaluation', raw_evaluation(2, [1.7e308] * 4)),
        ('checkpoint', raw_checkpoint(1, _header_blob(b'{"a":' * 1000 + b'1' + b'}' * 1000))),
        ('checkpoint', raw_checkpoint(1, _header_blob(
            offsets.replace('[0, 1]', '[0, 1e999]').encode()))),
        ('checkpoint', raw_checkpoint(1, struct.pack('<Q', len(listed)) + listed
                                      + blob[8 + length:])),
    ]


def dropped_lines(log: str) -> int:
    """:return: How many evaluations and checkpoints of /r1 a supervisor's log says it dropped."""
    return log.count('/r1: evaluation dropped:') + log.count('/r1: checkpoint dropped:')


def test_the_six_killers_are_dropped_and_survive_restarts(processes, ros_context, tmp_path):
    params = ('trainers:=["/r1"]', f'store_dir:={tmp_path / "store"}', 'test:=mean')
    sup, trainer, diag = start_supervised(processes, ros_context, *params, node='attacker')
    feed(trainer, diag, sup, 0, IMPROVING[0])
    for n, (topic, msg) in enumerate(killers(), 1):
        (trainer.evaluation_pub if topic == 'evaluation' else trainer.checkpoint_pub).publish(msg)
        until_status(diag, '/r1', lambda s: s.dropped_messages >= n, sup,
                     what=f'killer {n} dropped')
    assert sup.alive()
    # Transient-local replays them to a restarted supervisor: it must survive that too.
    for life in range(2):
        sup.stop(signal.SIGKILL)
        sup = start(processes, ros_context.domain_id, *params, name=f'again{life}')
        until_status(diag, '/r1', lambda s: s.checkpoints == 1, sup)
        # Each killer replayed to this life and dropped by it (its own log says so); a killer
        # that still kills ends the wait at once, with the exit code and the log.
        wait_for(lambda: dropped_lines(sup.output()) >= len(killers()), 60,
                 'every killer replayed and dropped', proc=sup)
        assert sup.alive()
    feed(trainer, diag, sup, 1, IMPROVING[1])  # and it still works
    status = until_status(diag, '/r1', lambda s: s.evaluations == 2, sup)
    assert status.dropped_messages >= len(killers()) and sup.alive()


def test_authenticated_path_and_refused_forgeries(processes, ros_context, tmp_path):
    key = tmp_path / 'key'
    key.write_bytes(b'a shared secret of 32 bytes.....\n')
    sup = start(processes, ros_context.domain_id, 'trainers:=["/r1"]',
                f'auth_key_file:={key}')
    node = ros_context.node('signed')
    trainer = StandInTrainer(node, '/r1', key=key.read_bytes().strip())
    forger = StandInTrainer(ros_context.node('forger'), '/r1', serve=False)
    diag = DiagnosticsListener(node)
    wait_for(trainer.subscribed, 30, 'supervisor subscriptions', proc=sup)
    for i in range(3):
        feed(trainer, diag, sup, i, IMPROVING[i])
    # An unsigned collapse on the same topic: refused and counted, no revert.
    forger.evaluate(3, [-1000.0] * 20)
    until_status(diag, '/r1', lambda s: s.dropped_messages >= 2, sup)  # evaluation + weights
    assert trainer.reverts() == [] and 'not signed' in sup.output()
    # A signed collapse: a signed revert request, which the stand-in verified.
    trainer.evaluate(3, [-1000.0] * 20)
    wait_for(lambda: trainer.accepted, 30, 'a signed revert', proc=sup)
    assert trainer.reverts()[0].checkpoint_id == 2 and trainer.reverts()[0].trigger_id == 3


def test_safety_parameters_can_be_locked(processes, ros_context):
    sup = start(processes, ros_context.domain_id, 'trainers:=["/r1"]',
                'lock_safety_parameters:=true')
    node = ros_context.node('operator')
    client = node.create_client(SetParameters, '/ctrlz_supervisor/set_parameters')
    zero = Parameter(name='threshold', value=ParameterValue(
        type=ParameterType.PARAMETER_DOUBLE, double_value=0.0))
    future = call_until_answered(client, SetParameters.Request(parameters=[zero]), 60,
                                 'set_parameters answer', proc=sup)
    result = future.result().results[0]
    assert not result.successful and 'read-only' in result.reason


def test_a_decided_revert_survives_sigkill_before_the_trainer_accepts(processes, ros_context,
                                                                       tmp_path):
    params = ('trainers:=["/r1"]', f'store_dir:={tmp_path / "store"}', 'revert_attempts:=1000',
              'revert_backoff_s:=0.2')
    sup = start(processes, ros_context.domain_id, *params)
    node = ros_context.node('standin')
    trainer = StandInTrainer(node, '/r1', refuse_first=10 ** 6)  # busy: the plan stays pending
    diag = DiagnosticsListener(node)
    wait_for(trainer.subscribed, 30, 'supervisor subscriptions', proc=sup)
    for i in range(3):
        feed(trainer, diag, sup, i, IMPROVING[i])
    trainer.evaluate(3, [-1000.0] * 20)
    wait_for(lambda: trainer.reverts(), 30, 'a first (refused) attempt', proc=sup)
    sup.stop(signal.SIGKILL)
    trainer._refuse = 0  # the trainer is free again
    sup = start(processes, ros_context.domain_id, *params, name='restarted')
    wait_for(lambda: trainer.accepted, 30, 'the resumed revert', proc=sup)
    assert trainer.accepted == {(2, 3)}
    status = until_status(diag, '/r1', lambda s: s.reverts == 1, sup)
    assert status.evaluations == 4 and 'resuming the revert to checkpoint 2' in sup.output()


def test_counters_equal_the_trainers_after_random_sigkills(processes, ros_context, tmp_path):
    params = ('trainers:=["/r1"]', f'store_dir:={tmp_path / "store"}', 'revert_backoff_s:=0.1',
              'revert_attempts:=1000', 'revert_timeout_s:=1.0')
    sup = start(processes, ros_context.domain_id, *params)
    node = ros_context.node('standin')
    trainer = StandInTrainer(node, '/r1')
    diag = DiagnosticsListener(node)
    wait_for(trainer.subscribed, 30, 'supervisor subscriptions', proc=sup)
    total, stop = 150, threading.Event()

    def publish():
        for cid in range(total):
            if stop.is_set():
                return
            collapse = cid % 10 == 9  # a collapse, then recovery: a revert per 10
            trainer.evaluate(cid, [-1000.0 - cid] * 10 if collapse else
                             [float(cid + j) for j in range(10)], weights=False)
            time.sleep(0.03)  # pacing the stream under test, not a wait for a state

    rng = random.Random(8)
    thread = threading.Thread(target=publish)
    thread.start()
    try:
        for life in range(5):  # kills at random moments, during writes included
            time.sleep(rng.uniform(0.2, 1.0))  # a random kill moment, not a wait for a state
            sup.stop(signal.SIGKILL)
            sup = start(processes, ros_context.domain_id, *params, name=f'life{life}')
    finally:
        thread.join(60)
        stop.set()
    status = until_status(
        diag, '/r1', lambda s: s.evaluations == total and s.reverts == len(trainer.accepted)
        and dict(s.extra)['pending_writes'] == '0' and s.level == 0, sup, timeout=90,
        what='counters to settle')
    assert status.evaluations == total and status.checkpoints == total
    # A plan not yet sent when the next evaluation arrives is superseded (by design), so
    # there are at most total // 10 reverts; what matters is that both sides agree.
    assert 1 <= status.reverts == len(trainer.accepted) <= total // 10
    print(f'{status.reverts} reverts, {len(trainer.accepted)} accepted by the trainer, '
          f'{status.evaluations} evaluations after 5 SIGKILLs')
    assert dict(status.extra)['missed_evaluations'] == '0'
    assert not list((tmp_path / 'store').rglob('*.tmp'))


def wait_for_quietly(predicate, timeout: float) -> bool:
    return bool(poll(predicate, timeout, 0.02))


def rss_mb(pid: int) -> float:
    with open(f'/proc/{pid}/status') as stream:
        for line in stream:
            if line.startswith('VmRSS:'):
                return int(line.split()[1]) / 1024
    return 0.0


@pytest.mark.long  # 300 checkpoints of 2 MB
def test_memory_stays_bounded_with_300_checkpoints_of_2mb(processes, ros_context):
    bound = 128 * 1024 * 1024
    sup = start(processes, ros_context.domain_id, 'trainers:=["/r1"]',
                f'max_weights_bytes:={bound}', 'diagnostics_period_s:=0.1')
    node = ros_context.node('standin')
    trainer = StandInTrainer(node, '/r1')
    diag = DiagnosticsListener(node)
    wait_for(trainer.subscribed, 30, 'supervisor subscriptions', proc=sup)
    start_rss, peak = rss_mb(sup.proc.pid), 0.0

    def taken():
        s = diag.get('/r1')
        return 0 if s is None else weights(s) + int(dict(s.extra)['weights_evicted'])
    # 300 checkpoints of 2 MB must reach the supervisor. A loaded machine's DDS loses some
    # large samples (the topic keeps 4; a resend of a sample under repair only replaces it),
    # so publish new ones, about one per arrival, until 300 have arrived.
    published = 0
    while taken() < 300 and published < 900:
        before = taken()
        trainer.checkpoint_pub.publish(raw_checkpoint(
            published, tiny_checkpoint(published, size=512 * 1024)))  # 2 MB of float32
        trainer.evaluation_pub.publish(raw_evaluation(published, [float(published)] * 5))
        published += 1
        wait_for_quietly(lambda: taken() > before, 1.0)
        peak = max(peak, rss_mb(sup.proc.pid))
    assert sup.alive() and taken() >= 300, f'{taken()} of {published} checkpoints arrived'
    status = until_status(diag, '/r1', lambda s: s.evaluations == published, sup, timeout=60)
    peak = max(peak, rss_mb(sup.proc.pid))
    extra = dict(status.extra)
    print(f'RSS {start_rss:.0f} MB at start, {peak:.0f} MB peak; bound {bound >> 20} MB; '
          f'{taken()} checkpoints of 2 MB taken ({published} published); weights '
          f'{extra["weights_bytes"]} bytes, {extra["weights_evicted"]} evicted')
    assert int(extra['weights_bytes']) <= bound and int(extra['weights_evicted']) > 200
    assert peak < bound / 2 ** 20 + 100


def test_dds_security_is_not_in_our_fast_dds_wheels(tmp_path, domain_id):
    """The README says SROS2 cannot be enabled with these wheels; check that it still holds."""
    import os
    import subprocess
    import sys
    enclave = tmp_path / 'keystore' / 'enclaves' / 'ctrlz'
    enclave.mkdir(parents=True)
    for name in ('identity_ca.cert.pem', 'cert.pem', 'key.pem', 'permissions_ca.cert.pem',
                 'governance.p7s', 'permissions.p7s'):
        (enclave / name).write_text('placeholder\n')
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain_id), ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST',
               ROS_SECURITY_ENABLE='true', ROS_SECURITY_STRATEGY='Enforce',
               ROS_SECURITY_KEYSTORE=str(tmp_path / 'keystore'))
    probe = ('import rclpy\nrclpy.init(args=["--ros-args", "--enclave", "/ctrlz"])\n'
             'rclpy.create_node("probe")\n')
    out = subprocess.run([sys.executable, '-c', probe], env=env, capture_output=True,
                         text=True, timeout=60)
    if out.returncode == 0:
        pytest.skip('this Fast DDS has the security plugins: add an encrypted-domain test')
    assert "doesn't have the security libraries" in out.stderr


def test_trainer_answers_a_flood_and_verifies_signatures(processes, ros_context, tmp_path):
    from ctrlz_msgs_py import names
    from ctrlz_msgs_py.convert import revert_request_to_srv, revert_result_from_srv
    from ctrlz_msgs_py.qos import REVERT_SERVICE_QOS
    from ctrlz_msgs_py.records import RevertRequest
    from rcl_interfaces.srv import SetParametersAtomically
    from experiments.launch import node_argv
    from test_trainer_ros import params

    key = tmp_path / 'key'
    key.write_bytes(b'another shared secret, 32 bytes.')
    trainer = processes(node_argv('agent_node', 'trainer', '-r', '__ns:=/t', *params(
        'env:=InvertedPendulum-v5', 'algo:=reinforce', 'total_steps:=10000000',
        'train_episodes:=3', 'eval_episodes:=2', 'progress_period_s:=0.5',
        f'auth_key_file:={key}')), ros_context.domain_id, name='trainer')
    node = ros_context.node('flooder')
    clients = [node.create_client(SetParametersAtomically, names.revert_service('/t'),
                                  qos_profile=REVERT_SERVICE_QOS) for _ in range(10)]
    wait_for(lambda: all(c.service_is_ready() for c in clients), 60, 'revert service',
             proc=trainer)
    wait_for(lambda: 'checkpoint 0 at step' in trainer.output(), 60, 'a first checkpoint',
             proc=trainer)
    steps_before = trainer.output().count('steps/s')
    flood = [clients[i % 10].call_async(revert_request_to_srv(RevertRequest(10 ** 6 + i,
                                                                           reason='x' * 4000)))
             for i in range(300)]
    signed = clients[0].call_async(revert_request_to_srv(
        RevertRequest(0, trigger_id=1), key=key.read_bytes().strip(), namespace='/t'))
    wait_for(lambda: all(f.done() for f in flood) and signed.done(), 60, 'every answer',
             proc=trainer)
    assert all('not signed' in revert_result_from_srv(f.result()).reason for f in flood)
    answer = revert_result_from_srv(signed.result())
    assert answer.successful, answer.reason
    # Training went on through the flood, and the log stayed short (reasons are clipped,
    # refusals throttled).
    wait_for(lambda: trainer.output().count('steps/s') > steps_before + 2, 30, 'progress',
             proc=trainer)
    assert 'x' * 201 not in trainer.output() and len(trainer.output()) < 200_000
