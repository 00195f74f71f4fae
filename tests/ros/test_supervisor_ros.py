"""Integration: the real supervisor process against a scripted stand-in trainer over DDS."""

import os
from pathlib import Path
import signal

from ament_index_python.packages import get_package_prefix
from ctrlz_msgs_py import names
from ctrlz_msgs_py.convert import checkpoint_label
from ctrlz_msgs_py.records import LEVEL_ERROR
from experiments.launch import node_argv
import pytest
from std_msgs.msg import Float64MultiArray, MultiArrayDimension, UInt8MultiArray

from conftest import wait_for
from standin import DiagnosticsListener, StandInTrainer, tiny_checkpoint


IMPROVING = [[10.0 * i + j for j in range(20)] for i in range(6)]


def supervisor_argv(*params: str):
    """Exactly what `ros2 run ctrlz_ros supervisor --ros-args ...` runs."""
    return node_argv('ctrlz_ros', 'supervisor', *[arg for p in params for arg in ('-p', p)])


def start(processes, domain, *params, name='supervisor'):
    return processes(supervisor_argv('diagnostics_period_s:=0.2', 'revert_backoff_s:=0.2',
                                     *params), domain, name=name)


def start_supervised(processes, ros_context, *params, node='standin', name='supervisor'):
    """Start the supervisor and a stand-in trainer for ``/r1``; :return: (sup, trainer, diag)
    once the supervisor has subscribed."""
    sup = start(processes, ros_context.domain_id, *params, name=name)
    standin = ros_context.node(node)
    trainer = StandInTrainer(standin, '/r1')
    diag = DiagnosticsListener(standin)
    wait_for(trainer.subscribed, 30, 'supervisor subscriptions', proc=sup)
    return sup, trainer, diag


def forget_node(ros_context, node):
    """Take a test node off the graph: its publishers go, so nothing is replayed from them."""
    ros_context.executor.remove_node(node)
    ros_context.nodes.remove(node)
    node.destroy_node()


def until_status(diag, ns, predicate, proc, timeout=30.0, what=''):
    return wait_for(lambda: (s := diag.get(ns)) is not None and predicate(s) and s,
                    timeout, what or f'status of {ns}', proc=proc)


def weights(status) -> int:
    return int(dict(status.extra)['weights'])


def feed(trainer, diag, proc, checkpoint_id, returns, with_weights=True):
    """Publish one evaluation (and its weights) and wait until the supervisor has both.

    A real trainer sends one checkpoint per N + M episodes; pacing the stand-in the same way
    keeps the test about the supervisor, not about DDS queue depths under a burst.
    """
    before = diag.get(trainer.namespace)
    count = 0 if before is None else before.evaluations
    held = 0 if before is None else weights(before)
    trainer.evaluate(checkpoint_id, returns, weights=with_weights)
    until_status(diag, trainer.namespace,
                 lambda s: s.evaluations > count and (weights(s) > held or not with_weights),
                 proc, what=f'checkpoint {checkpoint_id} recorded')


def test_improving_sequence_gives_no_revert(processes, ros_context):
    sup = start(processes, ros_context.domain_id, 'trainers:=["/r1"]')
    node = ros_context.node('standin')
    trainer = StandInTrainer(node, '/r1')
    diag = DiagnosticsListener(node)
    wait_for(trainer.subscribed, 30, 'supervisor subscriptions', proc=sup)
    for i, returns in enumerate(IMPROVING):
        feed(trainer, diag, sup, i, returns)
    status = until_status(diag, '/r1', lambda s: s.evaluations == len(IMPROVING), sup)
    assert trainer.reverts() == []
    assert status.reverts == 0
    assert status.checkpoints == len(IMPROVING)
    assert status.best_checkpoint == len(IMPROVING) - 1
    # Each evaluation overlaps the previous one by half: rho = 1 - 0.5 * 0.5 * 0.5 = 0.875.
    assert status.last_min_rho == pytest.approx(0.875)
    assert weights(status) == len(IMPROVING)


def test_collapse_gives_exactly_one_revert_to_the_best_checkpoint(processes, ros_context):
    sup = start(processes, ros_context.domain_id, 'trainers:=["/r1"]', 'threshold:=0.1')
    node = ros_context.node('standin')
    trainer = StandInTrainer(node, '/r1')
    diag = DiagnosticsListener(node)
    wait_for(trainer.subscribed, 30, 'supervisor subscriptions', proc=sup)
    for i in range(4):
        feed(trainer, diag, sup, i, IMPROVING[i])
    trainer.evaluate(4, [r - 200.0 for r in IMPROVING[0]])  # every return below all others
    wait_for(lambda: trainer.reverts(), 30, 'a revert call', proc=sup)
    # After the revert the policy is as good as the checkpoint it came back to.
    trainer.evaluate(5, IMPROVING[3])
    status = until_status(diag, '/r1', lambda s: s.evaluations == 6 and s.reverts == 1, sup)
    calls = trainer.reverts()
    assert len(calls) == 1
    assert calls[0].checkpoint_id == 3  # ties at rho 0 broken by the higher mean
    assert calls[0].rho == pytest.approx(0.0)
    assert 'checkpoint 3' in calls[0].reason
    assert status.last_revert_target == 3


def test_reevaluation_of_a_revert_target_is_pooled_and_dilutes_its_luck(processes, ros_context):
    sup = start(processes, ros_context.domain_id, 'trainers:=["/r1"]', 'threshold:=0.1')
    node = ros_context.node('standin')
    trainer = StandInTrainer(node, '/r1')
    diag = DiagnosticsListener(node)
    wait_for(trainer.subscribed, 30, 'supervisor subscriptions', proc=sup)
    lucky = [r + 100.0 for r in IMPROVING[1]]
    for i, returns in enumerate([IMPROVING[0], lucky, IMPROVING[2]]):
        feed(trainer, diag, sup, i, returns)
    wait_for(lambda: trainer.reverts(), 30, 'a revert to the lucky checkpoint', proc=sup)
    assert trainer.reverts()[0].checkpoint_id == 1
    # The restored checkpoint is evaluated again: its record pools both, and is no test.
    trainer.reevaluate(1, IMPROVING[1], 1)
    status = until_status(diag, '/r1', lambda s: dict(s.extra)['reevaluations'] == '1', sup)
    assert status.evaluations == 3 and status.checkpoints == 3 and len(trainer.reverts()) == 1
    # Against the pooled record, a policy as good as checkpoint 2 is no longer a collapse.
    feed(trainer, diag, sup, 3, IMPROVING[2])
    status = until_status(diag, '/r1', lambda s: s.evaluations == 4, sup)
    assert status.last_min_rho >= 0.1 and len(trainer.reverts()) == 1


def test_two_trainers_are_supervised_independently(processes, ros_context):
    # No trainers given: the supervisor discovers both on the graph.
    sup = start(processes, ros_context.domain_id, 'discovery_period_s:=0.2')
    node = ros_context.node('standin')
    a, b = StandInTrainer(node, '/a'), StandInTrainer(node, '/b')
    diag = DiagnosticsListener(node)
    wait_for(lambda: a.subscribed() and b.subscribed(), 30, 'discovery of /a and /b', proc=sup)
    for i in range(3):
        feed(a, diag, sup, i, IMPROVING[i])
        feed(b, diag, sup, i, IMPROVING[i])
    a.evaluate(3, [-1000.0] * 20)  # only /a collapses
    b.evaluate(3, IMPROVING[3])
    wait_for(lambda: a.reverts(), 30, 'the revert of /a', proc=sup)
    until_status(diag, '/b', lambda s: s.evaluations == 4, sup)
    until_status(diag, '/a', lambda s: s.reverts == 1, sup)
    assert [c.checkpoint_id for c in a.reverts()] == [2]
    assert b.reverts() == []
    assert diag.get('/b').reverts == 0 and diag.get('/b').best_checkpoint == 3


def test_restarted_supervisor_resumes_its_history(processes, ros_context, tmp_path):
    store = tmp_path / 'store'
    params = ('trainers:=["/r1"]', f'store_dir:={store}')
    sup = start(processes, ros_context.domain_id, *params)
    first = ros_context.node('standin_first_life')
    trainer = StandInTrainer(first, '/r1')
    diag = DiagnosticsListener(first)
    wait_for(trainer.subscribed, 30, 'supervisor subscriptions', proc=sup)
    for i in range(4):
        feed(trainer, diag, sup, i, IMPROVING[i])
    # Acknowledged as durable: the writer thread has fsynced everything it was given.
    until_status(diag, '/r1', lambda s: dict(s.extra)['pending_writes'] == '0', sup)
    sup.stop(signal.SIGKILL)  # a crash, not a clean exit: the writes must already be durable
    # The publishers go away too, so nothing is replayed: what comes back comes from disk.
    forget_node(ros_context, first)
    files = sorted(p.name for p in (store / 'r1' / 'runs' / 'standin' / 'checkpoints').iterdir())
    assert files == [f'{i:010d}.safetensors' for i in range(4)]

    sup2 = start(processes, ros_context.domain_id, *params, name='supervisor2')
    second = ros_context.node('standin_second_life')
    trainer2 = StandInTrainer(second, '/r1')
    diag2 = DiagnosticsListener(second)
    status = until_status(diag2, '/r1', lambda s: True, sup2)
    assert status.checkpoints == 4 and status.last_checkpoint == 3 and status.best_checkpoint == 3
    wait_for(trainer2.subscribed, 30, 'supervisor subscriptions', proc=sup2)
    trainer2.evaluate(4, [-50.0] * 20)  # collapse: compared against the remembered history
    wait_for(lambda: trainer2.reverts(), 30, 'a revert after restart', proc=sup2)
    assert trainer2.reverts()[0].checkpoint_id == 3
    assert 'resumed 4 checkpoints' in sup2.output()


def test_garbage_on_every_topic_keeps_supervisor_and_history(processes, ros_context, tmp_path):
    store = tmp_path / 'store'
    sup = start(processes, ros_context.domain_id, 'trainers:=["/r1"]', f'store_dir:={store}',
                'max_checkpoint_bytes:=100000')
    node = ros_context.node('standin')
    trainer = StandInTrainer(node, '/r1')
    diag = DiagnosticsListener(node)
    wait_for(trainer.subscribed, 30, 'supervisor subscriptions', proc=sup)
    for i in (0, 2, 4):  # ids need only increase
        feed(trainer, diag, sup, i, IMPROVING[i])

    def evaluation(label, data):
        msg = Float64MultiArray()
        msg.layout.dim = [MultiArrayDimension(label=label, size=len(data), stride=len(data)),
                          MultiArrayDimension(label='run/standin', size=1, stride=1)]
        msg.data = [float(x) for x in data]
        return msg

    def checkpoint(label, blob):
        msg = UInt8MultiArray()
        msg.layout.dim = [MultiArrayDimension(label=label, size=len(blob), stride=len(blob))]
        msg.data = blob
        return msg

    bad_evaluations = [
        evaluation('nonsense', [1.0, 2.0]),                         # bad label
        evaluation('checkpoint/-4', [1.0]),                         # bad id
        Float64MultiArray(data=[1.0, 2.0]),                          # no layout
        evaluation(checkpoint_label(5), [1.0, float('nan'), 3.0]),  # NaN return
        evaluation(checkpoint_label(6), [float('inf')] * 3),        # inf returns
        evaluation(checkpoint_label(7), []),                        # no returns
        evaluation(checkpoint_label(2), [5.0] * 20),                # duplicate id, new data
        evaluation(checkpoint_label(3), [-1e9] * 20),               # out of order
    ]
    valid = tiny_checkpoint(8)
    bad_checkpoints = [
        checkpoint(checkpoint_label(8), os.urandom(5000)),          # garbage blob
        checkpoint(checkpoint_label(8), valid[:-10]),               # truncated
        checkpoint(checkpoint_label(9), valid),                     # label/metadata mismatch
        checkpoint('checkpoint/x', valid),                          # bad label
        checkpoint(checkpoint_label(8), tiny_checkpoint(8, size=50_000)),  # oversized
        checkpoint(checkpoint_label(2), tiny_checkpoint(2)),        # already stored
    ]
    dropped = 0
    for msg in bad_evaluations + bad_checkpoints[:-1]:
        (trainer.evaluation_pub if isinstance(msg, Float64MultiArray)
         else trainer.checkpoint_pub).publish(msg)
        dropped += 1
        until_status(diag, '/r1', lambda s: s.dropped_messages >= dropped, sup,
                     what=f'garbage message {dropped} dropped')
    # The last one is a replay of what is stored: refused quietly, not counted as garbage.
    trainer.checkpoint_pub.publish(bad_checkpoints[-1])
    status = diag.get('/r1')
    assert sup.alive()
    assert status.checkpoints == 3 and status.evaluations == 3 and status.reverts == 0
    # Still working: a valid collapse after the garbage is caught. Its weights follow the
    # replay on the same topic, so once they are held the replay has been handled too.
    trainer.evaluate(10, [-500.0] * 20)
    wait_for(lambda: trainer.reverts(), 30, 'a revert after garbage', proc=sup)
    assert trainer.reverts()[0].checkpoint_id == 4
    status = until_status(diag, '/r1', lambda s: weights(s) == 4, sup)
    assert status.dropped_messages == len(bad_evaluations) + len(bad_checkpoints) - 1
    assert status.checkpoints == 4
    out = sup.output()
    for fragment in ('bad label', 'non-finite return', 'truncated', 'more than the limit',
                     'ids must increase', 'label says 9, metadata says 8'):
        assert fragment in out.lower() or fragment in out, fragment
    assert 'Traceback' not in out


def test_failed_revert_is_retried_with_backoff_then_given_up(processes, ros_context):
    sup = start(processes, ros_context.domain_id, 'trainers:=["/r1"]', 'revert_attempts:=3')
    node = ros_context.node('standin')
    trainer = StandInTrainer(node, '/r1', refuse_first=10)
    diag = DiagnosticsListener(node)
    wait_for(trainer.subscribed, 30, 'supervisor subscriptions', proc=sup)
    trainer.evaluate(0, IMPROVING[2], weights=False)  # weights are optional
    trainer.evaluate(1, [0.0] * 20, weights=False)
    status = until_status(diag, '/r1', lambda s: s.failed_reverts == 1, sup, timeout=30)
    assert len(trainer.reverts()) == 3
    assert status.level == LEVEL_ERROR and 'gave up' in status.message
    assert status.reverts == 0 and sup.alive()
    assert 'trainer refused: busy' in sup.output()


def test_revert_to_absent_service_is_retried_and_succeeds_when_it_appears(processes,
                                                                          ros_context):
    sup = start(processes, ros_context.domain_id, 'trainers:=["/r1"]', 'revert_attempts:=20')
    node = ros_context.node('standin')
    trainer = StandInTrainer(node, '/r1', serve=False)
    diag = DiagnosticsListener(node)
    wait_for(trainer.subscribed, 30, 'supervisor subscriptions', proc=sup)
    trainer.evaluate(0, IMPROVING[2])
    trainer.evaluate(1, [0.0] * 20)
    until_status(diag, '/r1', lambda s: 'not available' in s.message, sup)
    server = StandInTrainer(ros_context.node('standin_service'), '/r1')  # the service appears
    until_status(diag, '/r1', lambda s: s.reverts == 1, sup)
    assert [c.checkpoint_id for c in server.reverts()] == [0]


def test_revert_service_found_ready_is_checked_again_after_a_failure(processes, ros_context):
    # The readiness check is a graph query, made off the revert path once per trainer: a
    # service that leaves afterwards costs one timeout, and every retry checks it again.
    sup = start(processes, ros_context.domain_id, 'trainers:=["/r1"]', 'revert_attempts:=50',
                'revert_timeout_s:=1.0')
    node = ros_context.node('standin')
    trainer = StandInTrainer(node, '/r1')
    diag = DiagnosticsListener(node)
    wait_for(trainer.subscribed, 30, 'supervisor subscriptions', proc=sup)
    feed(trainer, diag, sup, 0, IMPROVING[2])
    feed(trainer, diag, sup, 1, IMPROVING[3])
    trainer.evaluate(2, [0.0] * 20)
    until_status(diag, '/r1', lambda s: s.reverts == 1, sup)
    node.destroy_service(trainer.service)  # the trainer's service leaves
    trainer.evaluate(3, [0.0] * 20)
    until_status(diag, '/r1', lambda s: 'not available' in s.message, sup)
    assert 'no response within 1 s' in sup.output()  # sent unchecked, then checked
    server = StandInTrainer(ros_context.node('standin_service'), '/r1')  # it comes back
    until_status(diag, '/r1', lambda s: s.reverts == 2, sup)
    assert [(c.checkpoint_id, c.trigger_id) for c in server.reverts()] == [(1, 3)]


def test_invalid_parameter_is_refused_with_a_clear_error(processes, domain_id):
    sup = start(processes, domain_id, 'test:=median')
    sup.proc.wait(30)
    assert sup.proc.returncode != 0
    assert 'test must be one of mann_whitney, gaussian, mean' in sup.output()


def test_doubles_accept_integer_literals(processes, ros_context):
    # `-p threshold:=0` parses as an integer; the supervisor takes it as 0.0 (it exited 2).
    from rclpy.parameter_client import AsyncParameterClient

    sup = start(processes, ros_context.domain_id, 'threshold:=0', 'revert_timeout_s:=3')
    client = AsyncParameterClient(ros_context.node('param_probe'), '/ctrlz_supervisor')
    wait_for(client.services_are_ready, 60, 'the parameter services', proc=sup)
    future = client.get_parameters(['threshold', 'revert_timeout_s'])
    wait_for(future.done, 30, 'get_parameters', proc=sup)
    assert [v.double_value for v in future.result().values] == [0.0, 3.0]
    assert sup.alive()


def test_ament_index_lists_the_packages_and_their_executables():
    from ament_index_python.packages import get_packages_with_prefixes
    packages = get_packages_with_prefixes()
    for pkg in ('ctrlz_msgs_py', 'ctrlz_ros', 'agent_node'):
        assert pkg in packages
    for pkg, exe in (('ctrlz_ros', 'supervisor'), ('agent_node', 'trainer')):
        path = Path(get_package_prefix(pkg)) / 'lib' / pkg / exe
        assert path.is_file() and os.access(path, os.X_OK), path


def test_ros2_run_lookup_starts_a_node_on_the_graph(processes, ros_context):
    sup = start(processes, ros_context.domain_id, 'threshold:=0.1')
    node = ros_context.node('observer')
    wait_for(lambda: ('ctrlz_supervisor', '/') in node.get_node_names_and_namespaces(), 30,
             'ctrlz_supervisor on the graph', proc=sup)
    assert sup.stop() == 0  # Ctrl-C is a clean exit
    assert names.DIAGNOSTICS_TOPIC == '/diagnostics'
