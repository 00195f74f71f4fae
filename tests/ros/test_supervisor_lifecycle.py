"""The supervisor as a ROS user meets it: Ctrl-C at any moment, parameters applied at run time
or read-only, ``ros2 param dump`` round trips, ``use_sim_time``, and its decisions as data.

Every test starts the real supervisor (as ``ros2 run`` would) in a domain of its own, talks to
it through the real parameter services and topics, and stops it with a real SIGINT.
"""

import os
import signal
import threading
import time

from ctrlz_msgs_py import names
from ctrlz_msgs_py.entry import PHASES
from ctrlz_msgs_py.diagnostics import decision_from_msg
from ctrlz_msgs_py.polling import poll
from ctrlz_msgs_py.qos import DECISION_QOS, DIAGNOSTICS_QOS
from ctrlz_ros.core.decision_log import DECISIONS, read_decisions
from experiments.launch import node_env
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
import pytest
from rclpy.parameter import Parameter, parameter_value_to_python
from rclpy.parameter_client import AsyncParameterClient
import yaml

from conftest import wait_for
from standin import DiagnosticsListener, StandInTrainer
from test_supervisor_ros import (feed, forget_node, IMPROVING, start, start_supervised,
                                 supervisor_argv, until_status)


COLLAPSE = [0.0] * 20


def assert_clean_interrupt(sup, when: str, sig: int = signal.SIGINT):
    code = sup.stop(sig, timeout=30)
    out = sup.output()
    what = 'Ctrl-C' if sig == signal.SIGINT else signal.Signals(sig).name
    assert code == 0, f'{what} {when}: exit {code}\n{out[-3000:]}'
    for bad in ('FATAL', 'Traceback', 'RCLError', 'KeyboardInterrupt', 'terminate called',
                'Fatal Python error'):
        assert bad not in out, f'{what} {when}: {bad} in the output\n{out[-3000:]}'


def _call(future, what, proc):
    wait_for(future.done, 30, what, proc=proc)
    return future.result()


def _client(ros_context, proc, name='param_probe'):
    client = AsyncParameterClient(ros_context.node(name), '/ctrlz_supervisor')
    wait_for(client.services_are_ready, 60, 'the parameter services', proc=proc)
    return client


def _set(client, proc, **values):
    params = [Parameter(k, value=v) for k, v in values.items()]
    return _call(client.set_parameters(params), 'set_parameters', proc).results


# -- Ctrl-C -----------------------------------------------------------------------------------

@pytest.mark.parametrize('phase', PHASES)
def test_ctrl_c_during_start_up_exits_zero(processes, domain_id, tmp_path, phase):
    # CTRLZ_PAUSE_AT holds the supervisor in one start-up phase, so the Ctrl-C lands there on
    # any machine.
    sup = processes(supervisor_argv('trainers:=["/r1"]', f'store_dir:={tmp_path / "store"}'),
                    domain_id, env=node_env(domain_id, {'CTRLZ_PAUSE_AT': phase}))
    wait_for(lambda: f'ctrlz: paused at {phase}' in sup.output(), 120,
             f'the supervisor paused at {phase}', proc=sup)
    if phase != 'node':  # the node says so once built, before it spins
        assert 'supervising' not in sup.output()
    assert_clean_interrupt(sup, f'at start-up ({phase})')


@pytest.mark.parametrize('gap_ms', [1, 10, 50])
def test_two_ctrl_c_in_quick_succession_exit_zero(processes, domain_id, tmp_path, gap_ms):
    # A terminal's Ctrl-C and ros2 launch's forwarded SIGINT reach the node this far apart:
    # the second KeyboardInterrupt used to land in rclpy's C++ during destroy_node (pybind11:
    # terminate called, exit -6) or, later, kill the exiting process.
    sup = start(processes, domain_id, 'trainers:=["/r1"]', f'store_dir:={tmp_path / "store"}')
    wait_for(lambda: 'supervising' in sup.output(), 60, 'the supervisor to start', proc=sup)
    sup.interrupt()
    time.sleep(gap_ms / 1000)  # the gap under test, not a wait for a condition
    os.killpg(sup.proc.pid, signal.SIGINT)
    assert_clean_interrupt(sup, f'twice, {gap_ms} ms apart')


@pytest.mark.parametrize('sig', [signal.SIGINT, signal.SIGTERM], ids=['ctrl-c', 'sigterm'])
def test_a_stop_while_supervising_exits_zero_and_keeps_the_decisions(processes, ros_context,
                                                                     tmp_path, sig):
    # SIGTERM is a stop like Ctrl-C.
    store = tmp_path / 'store'
    sup = start(processes, ros_context.domain_id, 'trainers:=["/r1"]', f'store_dir:={store}')
    node = ros_context.node('standin')
    trainer = StandInTrainer(node, '/r1')
    diag = DiagnosticsListener(node)
    wait_for(trainer.subscribed, 30, 'supervisor subscriptions', proc=sup)
    for i in range(3):
        feed(trainer, diag, sup, i, IMPROVING[i])
    assert_clean_interrupt(sup, 'while supervising', sig)
    # A clean exit flushes the writer: every decision is in the file.
    assert [d.checkpoint for d in read_decisions(store / DECISIONS)] == [0, 1, 2]


def test_ctrl_c_inside_an_evaluation_callback_exits_zero_without_a_fatal_line(processes,
                                                                              ros_context):
    # Under ros2 launch the Ctrl-C landed in a callback halfway (2 of 15 launches): rclpy's
    # handler had shut the context down under it ("publisher's context is invalid") and the
    # KeyboardInterrupt came out of it, which the executor logs as FATAL with a stack. The
    # supervisor, held inside its evaluation callback (CTRLZ_PAUSE_AT), gets the Ctrl-C there.
    domain = ros_context.domain_id
    sup = processes(supervisor_argv('trainers:=["/r1"]'), domain,
                    env=node_env(domain, {'CTRLZ_PAUSE_AT': 'evaluation'}))
    trainer = StandInTrainer(ros_context.node('standin'), '/r1')
    wait_for(trainer.subscribed, 60, 'supervisor subscriptions', proc=sup)
    trainer.evaluate(0, IMPROVING[0], weights=False)
    wait_for(lambda: 'ctrlz: paused at evaluation' in sup.output(), 60,
             'the supervisor inside its evaluation callback', proc=sup)
    assert_clean_interrupt(sup, 'inside an evaluation callback')


@pytest.mark.parametrize('pending', ['service absent, retrying', 'request in flight'])
def test_ctrl_c_with_a_revert_pending_exits_zero(processes, ros_context, pending):
    sup = start(processes, ros_context.domain_id, 'trainers:=["/r1"]', 'revert_attempts:=1000',
                'revert_timeout_s:=60.0')
    node = ros_context.node('standin')
    absent = pending.startswith('service absent')
    trainer = StandInTrainer(node, '/r1', serve=not absent, respond_after_s=8.0)
    diag = DiagnosticsListener(node)
    wait_for(trainer.subscribed, 30, 'supervisor subscriptions', proc=sup)
    feed(trainer, diag, sup, 0, IMPROVING[3])
    trainer.evaluate(1, COLLAPSE)
    if absent:
        until_status(diag, '/r1', lambda s: 'not available' in s.message, sup)
    else:
        wait_for(trainer.requested.is_set, 30, 'the revert request', proc=sup)
    assert 'accepted the revert' not in sup.output()
    assert_clean_interrupt(sup, f'with a revert pending ({pending})')
    if not absent:  # answer the held request now, while the stand-in's node still exists
        trainer.release.set()
        wait_for(lambda: trainer.responses == 1, 10, 'the held response sent')


# -- parameters -------------------------------------------------------------------------------

def _query(send, what, proc, attempts: int = 3, timeout: float = 15.0):
    """An idempotent service call, sent again when its answer is lost: a response sent before
    the service has matched the client's response reader is dropped by the middleware ("failed
    to send response (timeout)" in the node's log), a discovery race, not the node's fault."""
    for attempt in range(1, attempts + 1):
        future = send()
        if poll(future.done, timeout, 0.05, give_up=lambda: not proc.alive()):
            return future.result()
        if not proc.alive() or attempt == attempts:
            return _call(future, what, proc)  # fails with the log (or the exit code)


def _dump(client, proc) -> dict:
    """What `ros2 param dump` does: list every name, then GetParameters for all of them."""
    listed = _query(client.list_parameters, 'list_parameters', proc).result.names
    values = _query(lambda: client.get_parameters(list(listed)), 'get_parameters', proc).values
    return {n: parameter_value_to_python(v) for n, v in zip(listed, values)}


@pytest.mark.parametrize('mode', ['discovery', 'explicit'])
def test_param_dump_round_trips_through_a_params_file(processes, ros_context, tmp_path, mode):
    from ctrlz_ros.core.config import iter_fields
    given = [] if mode == 'discovery' else [
        'trainers:=["/r1", "/r2"]', 'threshold:=0', 'history:=best_k', 'k:=3',
        f'store_dir:={tmp_path / "store"}', 'diagnostics_period_s:=0.5', 'stale_after_s:=0']
    sup = processes(supervisor_argv(*given), ros_context.domain_id, name='first')
    dumped = _dump(_client(ros_context, sup), sup)
    # Every parameter answered (in discovery mode this was {}: trainers was unset).
    assert set(dumped) >= {name for name, _, _, _ in iter_fields()}
    assert dumped['trainers'] == (['*'] if mode == 'discovery' else ['/r1', '/r2'])
    if mode == 'explicit':
        assert dumped['threshold'] == 0.0 and dumped['k'] == 3
    path = tmp_path / 'dump.yaml'
    path.write_text(yaml.safe_dump({'/ctrlz_supervisor': {'ros__parameters': dumped}}))
    assert_clean_interrupt(sup, 'after the dump')

    again = processes(supervisor_argv() + ['--params-file', str(path)], ros_context.domain_id,
                      name='second')
    assert _dump(_client(ros_context, again, 'param_probe2'), again) == dumped
    assert_clean_interrupt(again, 'after the reload')


@pytest.mark.parametrize('given, ties', [((), 'zero'), (('ties:=half',), 'half')])
def test_preset_paper_sets_the_defaults_and_an_explicit_value_wins(processes, ros_context,
                                                                   given, ties):
    sup = start(processes, ros_context.domain_id, 'preset:=paper', *given)
    names = ['preset', 'ties', 'test', 'threshold', 'history', 'max_reverts_per_checkpoint']
    client = _client(ros_context, sup)
    values = _query(lambda: client.get_parameters(names), 'get_parameters', sup).values
    assert dict(zip(names, map(parameter_value_to_python, values))) == {
        'preset': 'paper', 'ties': ties, 'test': 'mann_whitney', 'threshold': 0.1,
        'history': 'all', 'max_reverts_per_checkpoint': 0}
    assert 'preset paper in force: set test=mann_whitney' in sup.output()
    assert ('kept: ties=half' in sup.output()) == bool(given)
    assert_clean_interrupt(sup, 'after reading the preset back')


def test_read_only_parameters_are_described_and_refused(processes, ros_context):
    sup = start(processes, ros_context.domain_id, 'trainers:=["/r1"]')
    client = _client(ros_context, sup)
    described = _call(client.describe_parameters(['history', 'threshold', 'k', 'test']),
                      'describe_parameters', sup).descriptors
    by_name = {d.name: d for d in described}
    assert by_name['history'].read_only and by_name['k'].read_only
    assert not by_name['threshold'].read_only and not by_name['test'].read_only
    assert (by_name['threshold'].floating_point_range[0].from_value,
            by_name['threshold'].floating_point_range[0].to_value) == (0.0, 1.0)
    assert by_name['k'].integer_range[0].from_value == 1
    assert 'mann_whitney' in by_name['test'].additional_constraints
    (result,) = _set(client, sup, history='best_k')
    assert not result.successful and 'read-only' in result.reason
    (result,) = _set(client, sup, test='median')
    assert not result.successful and 'test must be one of' in result.reason
    (result,) = _set(client, sup, threshold=0.05)
    assert result.successful
    assert sup.alive()


def test_empty_trainers_discover_integers_set_doubles_and_the_lock_shows(processes,
                                                                         ros_context):
    # `-p trainers:=[]` reaches rclpy as a parameter of no type: it meant exit 2 ("got None").
    sup = start(processes, ros_context.domain_id, 'trainers:=[]', 'lock_safety_parameters:=true')
    client = _client(ros_context, sup)
    wait_for(lambda: 'supervising every trainer found' in sup.output(), 30, 'discovery mode',
             proc=sup)
    (trainers,) = _call(client.get_parameters(['trainers']), 'get trainers', sup).values
    assert parameter_value_to_python(trainers) == ['*']
    # The lock is in the descriptors, as `ros2 param describe` shows them.
    described = _call(client.describe_parameters(['threshold', 'test', 'stale_after_s']),
                      'describe_parameters', sup).descriptors
    by_name = {d.name: d for d in described}
    assert by_name['threshold'].read_only and by_name['test'].read_only
    assert not by_name['stale_after_s'].read_only
    # `ros2 param set /ctrlz_supervisor stale_after_s 0` sends an INTEGER: taken as 0.0.
    (result,) = _set(client, sup, stale_after_s=0)
    assert result.successful, result.reason
    (value,) = _call(client.get_parameters(['stale_after_s']), 'get', sup).values
    assert parameter_value_to_python(value) == 0.0 and isinstance(
        parameter_value_to_python(value), float)
    (result,) = _set(client, sup, threshold=0)
    assert not result.successful and 'read-only' in result.reason
    assert_clean_interrupt(sup, 'after the parameter checks')


def _rate(messages, seconds: float) -> float:
    before = len(messages)
    time.sleep(seconds)  # the window the rate is measured over, not a wait for a state
    return (len(messages) - before) / seconds


def test_diagnostics_period_is_applied_when_set(processes, ros_context):
    sup = start(processes, ros_context.domain_id, 'trainers:=["/r1"]')  # period 0.2 s
    node = ros_context.node('rate_probe')
    messages = []
    node.create_subscription(DiagnosticArray, names.DIAGNOSTICS_TOPIC, messages.append,
                             DIAGNOSTICS_QOS)
    wait_for(lambda: len(messages) >= 3, 30, '/diagnostics', proc=sup)
    fast = _rate(messages, 3.0)
    (result,) = _set(_client(ros_context, sup), sup, diagnostics_period_s=1.5)
    assert result.successful
    # The slow window starts after the re-created timer's first period: nothing of the old
    # rate is counted in it.
    time.sleep(1.6)  # part of the rate measurement, not a wait for a state
    slow = _rate(messages, 4.5)
    assert fast >= 2.5 and slow <= 1.2, (fast, slow)  # about 5/s, then about 0.67/s


def test_diagnostics_of_many_trainers_come_in_slices_that_cover_every_one(processes,
                                                                         ros_context):
    # One message per 50 trainers (evaluations run between the slices), each round whole.
    watched = [f'/s{i:03d}' for i in range(120)]
    sup = start(processes, ros_context.domain_id,
                'trainers:=[' + ', '.join(f'"{ns}"' for ns in watched) + ']')
    node = ros_context.node('slice_probe')
    messages = []
    node.create_subscription(DiagnosticArray, names.DIAGNOSTICS_TOPIC, messages.append,
                             DIAGNOSTICS_QOS)
    trainer = StandInTrainer(node, '/s007')
    diag = DiagnosticsListener(node)
    wait_for(lambda: len(messages) >= 9, 60, 'three rounds of /diagnostics', proc=sup)
    feed(trainer, diag, sup, 0, IMPROVING[1])  # a status that changes, among cached ones
    sizes = [len(m.status) for m in list(messages)]
    assert max(sizes) == 50 and set(sizes) <= {50, 20}, sizes
    assert set(diag.snapshot()) == set(watched)
    assert diag.get('/s007').evaluations == 1 and diag.get('/s008').evaluations == 0


def test_discovery_period_is_applied_when_set(processes, ros_context):
    sup = start(processes, ros_context.domain_id, 'discovery_period_s:=600.0')
    node = ros_context.node('standin')
    diag = DiagnosticsListener(node)
    trainer = StandInTrainer(node, '/found')
    client = _client(ros_context, sup)
    time.sleep(2.0)  # a window in which nothing must happen, not a wait for a state
    assert diag.get('/found') is None  # the first scan is 10 minutes away
    (result,) = _set(client, sup, discovery_period_s=0.2)
    assert result.successful
    wait_for(trainer.subscribed, 30, 'discovery with the new period', proc=sup)
    assert 'discovered trainer /found' in sup.output()


def test_revert_attempts_and_backoff_apply_from_the_next_attempt(processes, ros_context):
    sup = start(processes, ros_context.domain_id, 'trainers:=["/r1"]', 'revert_attempts:=1000',
                'revert_backoff_s:=30.0')
    node = ros_context.node('standin')
    trainer = StandInTrainer(node, '/r1', refuse_first=10_000)
    diag = DiagnosticsListener(node)
    wait_for(trainer.subscribed, 30, 'supervisor subscriptions', proc=sup)
    feed(trainer, diag, sup, 0, IMPROVING[3])
    trainer.evaluate(1, COLLAPSE)
    wait_for(lambda: len(trainer.reverts()) == 1, 30, 'the first attempt', proc=sup)
    # The retry is 30 s away; settings changed now apply from the next failure on.
    (a, b) = _set(_client(ros_context, sup), sup, revert_attempts=3, revert_backoff_s=0.1)
    assert a.successful and b.successful
    # The pending 30 s backoff was decided under the old setting; the new ones govern what
    # follows it, so the plan is given up after the 3rd attempt.
    until_status(diag, '/r1', lambda s: s.failed_reverts == 1, sup, timeout=60)
    assert len(trainer.reverts()) == 3


def test_the_revert_cap_retires_a_target_survives_a_crash_and_applies_when_set(
        processes, ros_context, tmp_path):
    store = tmp_path / 'store'
    params = ('trainers:=["/r1"]', f'store_dir:={store}', 'max_reverts_per_checkpoint:=1')
    sup, trainer, diag = start_supervised(processes, ros_context, *params,
                                          node='standin_first_life')
    feed(trainer, diag, sup, 0, IMPROVING[1])
    feed(trainer, diag, sup, 1, IMPROVING[3])  # the best
    trainer.evaluate(2, COLLAPSE)
    until_status(diag, '/r1', lambda s: s.reverts == 1, sup)
    trainer.evaluate(3, COLLAPSE)  # checkpoint 1 is retired after one revert: the next best
    status = until_status(diag, '/r1', lambda s: s.reverts == 2, sup)
    assert [r.checkpoint_id for r in trainer.reverts()] == [1, 0]
    assert dict(status.extra)['retired_checkpoints'] == '2'
    until_status(diag, '/r1', lambda s: dict(s.extra)['pending_writes'] == '0', sup)
    sup.stop(signal.SIGKILL)  # the counts must already be durable
    forget_node(ros_context, trainer.node)

    sup2, trainer2, diag2 = start_supervised(processes, ros_context, *params,
                                             node='standin_second_life', name='supervisor2')
    status = until_status(diag2, '/r1', lambda s: s.checkpoints == 4, sup2)
    assert dict(status.extra)['retired_checkpoints'] == '2' and status.reverts == 2
    feed(trainer2, diag2, sup2, 4, COLLAPSE)  # only collapses are left to compare: no revert
    assert trainer2.reverts() == [] and diag2.get('/r1').reverts == 2
    (result,) = _set(_client(ros_context, sup2), sup2, max_reverts_per_checkpoint=0)
    assert result.successful
    trainer2.evaluate(5, COLLAPSE)  # no cap: the paper's rule, back to the best
    wait_for(lambda: trainer2.reverts(), 30, 'a revert once the cap is off', proc=sup2)
    assert trainer2.reverts()[0].checkpoint_id == 1
    assert 'max_reverts_per_checkpoint set to 0' in sup2.output()


# -- clocks -----------------------------------------------------------------------------------

def test_use_sim_time_without_clock_keeps_every_timer_and_deadline(processes, ros_context):
    sup = start(processes, ros_context.domain_id, 'trainers:=["/r1"]', 'use_sim_time:=true',
                'revert_attempts:=20')
    node = ros_context.node('standin')
    stamps = []
    node.create_subscription(DiagnosticArray, names.DIAGNOSTICS_TOPIC,
                             lambda m: stamps.append(m.header.stamp.sec
                                                     + 1e-9 * m.header.stamp.nanosec),
                             DIAGNOSTICS_QOS)
    trainer = StandInTrainer(node, '/r1', refuse_first=2)
    diag = DiagnosticsListener(node)
    wait_for(lambda: len(stamps) >= 5, 30, 'diagnostics on sim time without /clock', proc=sup)
    assert set(stamps) == {0.0}  # the stamps are sim time, which has not started
    wait_for(trainer.subscribed, 30, 'supervisor subscriptions', proc=sup)
    feed(trainer, diag, sup, 0, IMPROVING[3])
    trainer.evaluate(1, COLLAPSE)
    # Two refusals, retried after the (steady) backoff, then accepted.
    until_status(diag, '/r1', lambda s: s.reverts == 1, sup, timeout=30)
    assert len(trainer.reverts()) == 3


# -- decisions as data ------------------------------------------------------------------------

def test_every_decision_is_published_and_appended_to_decisions_csv(processes, ros_context,
                                                                   tmp_path):
    store = tmp_path / 'store'
    sup = start(processes, ros_context.domain_id, 'trainers:=["/r1"]', f'store_dir:={store}')
    node = ros_context.node('standin')
    decisions = []
    node.create_subscription(DiagnosticStatus, names.decision_topic('/r1'),
                             lambda m: decisions.append(decision_from_msg(m)), DECISION_QOS)
    trainer = StandInTrainer(node, '/r1')
    diag = DiagnosticsListener(node)
    wait_for(lambda: trainer.subscribed() and node.count_publishers(
        names.decision_topic('/r1')) > 0, 30, 'supervisor topics', proc=sup)
    for i in range(3):
        feed(trainer, diag, sup, i, IMPROVING[i])
    trainer.evaluate(3, COLLAPSE)
    wait_for(lambda: len(decisions) == 4, 30, 'four decisions', proc=sup)
    assert [(d.checkpoint, d.revert, d.target) for d in decisions] == [
        (0, False, None), (1, False, None), (2, False, None), (3, True, 2)]
    last = decisions[-1]
    assert last.namespace == '/r1' and last.run_id == 'standin' and last.min_rho == 0.0
    assert (last.test, last.threshold, last.compared, last.returns) == ('mann_whitney', 0.1, 3,
                                                                        20)
    assert decisions[0].reason == 'no earlier checkpoint' and decisions[0].min_rho is None
    until_status(diag, '/r1', lambda s: s.reverts == 1 and dict(s.extra)['pending_writes'] == '0',
                 sup)
    assert read_decisions(store / DECISIONS) == decisions


def test_a_revert_in_flight_is_neither_replaced_nor_lost_and_every_accepted_one_counts(
        processes, ros_context):
    sup = start(processes, ros_context.domain_id, 'trainers:=["/r1"]')
    node = ros_context.node('standin')
    # Each response takes 2 s: the next evaluation's decision lands while it is on its way.
    trainer = StandInTrainer(node, '/r1', respond_after_s=2.0)
    diag = DiagnosticsListener(node)
    wait_for(trainer.subscribed, 30, 'supervisor subscriptions', proc=sup)
    feed(trainer, diag, sup, 0, IMPROVING[3])
    trainer.evaluate(1, COLLAPSE)
    wait_for(trainer.requested.is_set, 30, 'the first revert request', proc=sup)
    # A newer verdict while the call is in flight: the sent plan may already be applied, so it
    # stays until answered (not replaced), and is counted once accepted.
    trainer.evaluate(2, COLLAPSE)
    status = until_status(diag, '/r1', lambda s: s.reverts == 1, sup, timeout=30)
    assert len(trainer.accepted) == 1 and status.failed_reverts == 0
    # The next collapse after the answer is a revert of its own: both counted, as the trainer.
    trainer.evaluate(3, COLLAPSE)
    status = until_status(diag, '/r1', lambda s: s.reverts == 2, sup, timeout=30)
    assert len(trainer.accepted) == 2 and status.failed_reverts == 0
    assert sup.alive()


def test_decision_publisher_is_there_for_discovered_trainers(processes, ros_context):
    sup = start(processes, ros_context.domain_id, 'discovery_period_s:=0.2')
    node = ros_context.node('standin')
    got = threading.Event()
    node.create_subscription(DiagnosticStatus, names.decision_topic('/d1'),
                             lambda m: got.set(), DECISION_QOS)
    trainer = StandInTrainer(node, '/d1')
    diag = DiagnosticsListener(node)
    wait_for(trainer.subscribed, 30, 'discovery', proc=sup)
    wait_for(lambda: node.count_publishers(names.decision_topic('/d1')) > 0, 30,
             'the decision publisher', proc=sup)
    feed(trainer, diag, sup, 0, IMPROVING[0])
    wait_for(got.is_set, 30, 'a decision', proc=sup)
