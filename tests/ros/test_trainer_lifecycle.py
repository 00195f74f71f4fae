"""The trainer's lifecycle as a ROS user meets it: Ctrl-C at any moment, typed read-only parameters.

Every test starts the real trainer (as ``ros2 run`` would) in a domain of its own and sends it a
real SIGINT, as Ctrl-C in a terminal does.
"""

import os
import re
import signal
import time

from ctrlz_msgs_py import names
from ctrlz_msgs_py.entry import PHASES
from ctrlz_msgs_py.convert import evaluation_from_msg, revert_request_to_srv, revert_result_from_srv
from ctrlz_msgs_py.qos import EVALUATION_QOS
from ctrlz_msgs_py.records import RevertRequest
from experiments.launch import node_argv, node_env
import pytest
from rcl_interfaces.msg import ParameterType
from rcl_interfaces.srv import SetParametersAtomically
from rclpy.parameter import Parameter
from rclpy.parameter_client import AsyncParameterClient
from std_msgs.msg import Float64MultiArray

from conftest import call_until_answered, wait_for
from test_trainer_ros import params


# Long evaluation phases (1 training episode, 200 evaluation ones) so a signal or a revert can
# be aimed at one; the progress line names the phase every 0.2 s.
PHASED = ('env:=InvertedPendulum-v5', 'algo:=td3', 'hidden:=[16, 16]', 'start_steps:=50',
          'train_episodes:=1', 'eval_episodes:=200', 'batch_size:=16', 'progress_period_s:=0.2',
          'total_steps:=10000000')


def start_trainer(processes, domain, *extra, ns='/life'):
    return processes(node_argv('agent_node', 'trainer', '-r', f'__ns:={ns}',
                              *params(*PHASED, *extra)), domain, name='trainer')


def assert_clean_interrupt(trainer, when: str, sig: int = signal.SIGINT):
    code = trainer.stop(sig, timeout=30)
    out = trainer.output()
    what = 'Ctrl-C' if sig == signal.SIGINT else signal.Signals(sig).name
    assert code == 0, f'{what} {when}: exit {code}\n{out[-3000:]}'
    for bad in ('FATAL', 'Traceback', 'RCLError', 'KeyboardInterrupt', 'terminate called',
                'Fatal Python error'):
        assert bad not in out, f'{what} {when}: {bad} in the output\n{out[-3000:]}'


def _phase_seen(trainer, phase: str) -> bool:
    return re.search(rf'episode \d+ \({phase}\)', trainer.output()) is not None


@pytest.mark.parametrize('phase', PHASES)
def test_ctrl_c_during_start_up_exits_zero(processes, domain_id, phase):
    # CTRLZ_PAUSE_AT holds the trainer in one start-up phase (before its heavy imports, after
    # rclpy.init, with the node built), so the Ctrl-C lands there on any machine.
    trainer = processes(node_argv('agent_node', 'trainer', '-r', '__ns:=/life',
                                  *params(*PHASED)), domain_id, name='trainer',
                        env=node_env(domain_id, {'CTRLZ_PAUSE_AT': phase}))
    wait_for(lambda: f'ctrlz: paused at {phase}' in trainer.output(), 120,
             f'the trainer paused at {phase}', proc=trainer)
    if phase != 'node':  # the node says so once built, before it spins
        assert 'training td3 on' not in trainer.output()
    assert_clean_interrupt(trainer, f'at start-up ({phase})')


@pytest.mark.long  # a fault loop
def test_ctrl_c_during_training_exits_zero_every_time(processes, domain_id):
    # Repeated, because the old failure (a publish racing the shutdown) hit 2 times in 3.
    for attempt in range(3):
        trainer = start_trainer(processes, domain_id, 'train_episodes:=1000', 'eval_episodes:=1',
                                ns=f'/life{attempt}')
        wait_for(lambda: re.search(r'episode ([5-9]|\d\d+) \(train\)', trainer.output()), 90,
                 'training episodes', proc=trainer)
        assert_clean_interrupt(trainer, f'during training (attempt {attempt + 1})')


@pytest.mark.parametrize('phase', ['train', 'eval'])
def test_sigterm_is_a_stop_like_ctrl_c(processes, domain_id, phase):
    # SIGTERM (systemd, docker stop, kill, ros2 launch's escalation) shut rclpy's context down
    # under the running loop, whose next publish failed: "publisher's context is invalid".
    # Short episodes, so that a publish is never far off when the signal lands.
    extra = ('train_episodes:=1000', 'eval_episodes:=1') if phase == 'train' else ()
    trainer = start_trainer(processes, domain_id, *extra)
    wait_for(lambda: re.search(rf'episode ([5-9]|\d\d+) \({phase}\)', trainer.output()), 90,
             f'{phase} episodes', proc=trainer)
    assert_clean_interrupt(trainer, f'during {phase}', signal.SIGTERM)


@pytest.mark.parametrize('gap_ms', [1, 10, 50])
def test_two_ctrl_c_in_quick_succession_exit_zero(processes, domain_id, gap_ms):
    # A terminal's Ctrl-C and ros2 launch's forwarded SIGINT reach the node this far apart.
    # Full-size networks: updates of milliseconds, so the second signal meets the cleanup
    # (it cut node.stop()'s join short, and the process ended in std::terminate).
    trainer = start_trainer(processes, domain_id, 'hidden:=[256, 256]', 'train_episodes:=1000',
                            'eval_episodes:=1')
    wait_for(lambda: re.search(r'episode ([5-9]\d|\d\d\d+) \(train\)', trainer.output()), 120,
             'training updates', proc=trainer)
    trainer.interrupt()
    time.sleep(gap_ms / 1000)  # the gap under test, not a wait for a condition
    os.killpg(trainer.proc.pid, signal.SIGINT)
    assert_clean_interrupt(trainer, f'twice, {gap_ms} ms apart')


def test_ctrl_c_during_evaluation_exits_zero(processes, domain_id):
    trainer = start_trainer(processes, domain_id)
    wait_for(lambda: _phase_seen(trainer, 'eval'), 90, 'an evaluation phase', proc=trainer)
    assert_clean_interrupt(trainer, 'during an evaluation phase')


def test_ctrl_c_with_a_revert_pending_exits_zero(processes, ros_context):
    # Evaluation phases of seconds (3,000 short episodes), so that the request surely lands
    # inside one: a fast trainer ends 200 episodes before the response is back.
    trainer = start_trainer(processes, ros_context.domain_id, 'eval_episodes:=3000')
    node = ros_context.node('life_observer')
    evaluations = []
    node.create_subscription(Float64MultiArray, names.evaluation_topic('/life'),
                             lambda m: evaluations.append(evaluation_from_msg(m)), EVALUATION_QOS)
    client = node.create_client(SetParametersAtomically, names.revert_service('/life'))
    wait_for(lambda: evaluations, 120, 'the first evaluation', proc=trainer)
    wait_for(client.service_is_ready, 30, 'the revert service', proc=trainer)
    # A revert that arrives during an evaluation waits for the phase to end: it is pending.
    seen = len(re.findall(r'\(eval\)', trainer.output()))
    wait_for(lambda: len(re.findall(r'\(eval\)', trainer.output())) > seen + 1, 60,
             'the next evaluation phase', proc=trainer)
    # A second copy of a revert to the same checkpoint is answered "already scheduled".
    future = call_until_answered(
        client, revert_request_to_srv(RevertRequest(evaluations[0].checkpoint_id,
                                                    'lifecycle test')),
        30, 'the revert response', proc=trainer)
    result = revert_result_from_srv(future.result())
    assert result.successful, result.reason
    assert 'revert applied' not in trainer.output()  # still pending
    assert_clean_interrupt(trainer, 'with a revert pending')


def _call(future, what, proc):
    wait_for(future.done, 30, what, proc=proc)
    return future.result()


def test_fixed_parameters_are_read_only_with_ranges_and_doubles_take_integers(processes,
                                                                               ros_context):
    # lr:=1 and tau:=1 are integer literals for double parameters: accepted as 1.0.
    trainer = start_trainer(processes, ros_context.domain_id, 'lr:=1', 'tau:=1')
    node = ros_context.node('param_observer')
    client = AsyncParameterClient(node, '/life/ctrlz_trainer')
    wait_for(lambda: client.services_are_ready(), 60, 'the parameter services', proc=trainer)

    values = _call(client.get_parameters(['lr', 'tau']), 'get_parameters', trainer).values
    assert [(v.type, v.double_value) for v in values] == [(ParameterType.PARAMETER_DOUBLE, 1.0)] * 2

    # The sentinels (-1: the algorithm's value) show the values in force, read-only.
    values = _call(client.get_parameters(['discount', 'start_steps', 'run_id']),
                   'get_parameters', trainer).values
    assert (values[0].double_value, values[1].integer_value, values[2].string_value) == (
        0.99, 50, '')  # run_id: '' = a fresh id per start (the README says why)
    described = _call(client.describe_parameters(['total_steps', 'tau', 'algo', 'lr',
                                                  'progress_period_s', 'discount',
                                                  'start_steps']),
                      'describe_parameters', trainer).descriptors
    by_name = {d.name: d for d in described}
    assert by_name['discount'].read_only and by_name['start_steps'].read_only
    assert by_name['total_steps'].read_only
    assert by_name['total_steps'].integer_range[0].from_value == 1
    assert by_name['tau'].read_only and by_name['tau'].floating_point_range[0].to_value == 1.0
    assert by_name['algo'].read_only and 'td3' in by_name['algo'].additional_constraints
    assert by_name['lr'].read_only and 'learning rate' in by_name['lr'].description.lower()
    assert not by_name['progress_period_s'].read_only

    refused = _call(client.set_parameters([Parameter('lr', value=0.5)]), 'set lr',
                    trainer).results[0]
    assert not refused.successful and 'read-only' in refused.reason
    accepted = _call(client.set_parameters([Parameter('progress_period_s', value=2.0)]),
                     'set progress_period_s', trainer).results[0]
    assert accepted.successful, accepted.reason
    # An integer, as `ros2 param set ... progress_period_s 3` sends it: taken as 3.0.
    accepted = _call(client.set_parameters([Parameter('progress_period_s', value=3)]),
                     'set progress_period_s 3', trainer).results[0]
    assert accepted.successful, accepted.reason
    out_of_range = _call(client.set_parameters([Parameter('progress_period_s', value=0.0)]),
                         'set progress_period_s 0', trainer).results[0]
    assert not out_of_range.successful
    assert_clean_interrupt(trainer, 'after the parameter checks')
