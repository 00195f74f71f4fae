"""The ``ctrlz`` operator CLI, its pure parts: the status table, the decision feed, the export, the
help. Every subcommand against real nodes: ``tests/ros/test_cli_ros.py``.
"""

import subprocess

from ctrlz_msgs_py.codec import CheckpointMeta, encode_checkpoint
from ctrlz_msgs_py.records import DecisionRecord, Evaluation, SupervisorStatus
from ctrlz_ros.cli import export as cli_export
from ctrlz_ros.cli import CliError
from ctrlz_ros.cli.record import dependencies, message_definition
from ctrlz_ros.cli.status import render
from ctrlz_ros.cli.watch import DecisionFeed, stamp_text
import numpy as np
import pytest

from cli_runner import CTRLZ, ctrlz_into_a_closed_pipe

# The venv's console script (pip route), else the one on PATH (a sourced colcon workspace).
def test_status_table_lists_each_trainer():
    table = render([SupervisorStatus('/b', level=1, message='retrying', checkpoints=3,
                                     reverts=1, best_checkpoint=0, last_checkpoint=2,
                                     last_min_rho=0.0125),
                    SupervisorStatus('/a', checkpoints=1)])
    lines = table.splitlines()
    assert lines[0].split()[:3] == ['NAMESPACE', 'LEVEL', 'CHECKPOINTS']
    assert lines[1].split()[:3] == ['/a', 'OK', '1']
    assert lines[2].split() == ['/b', 'WARN', '3', '0', '2', '0.0125', '1', '0', 'retrying']


def test_decision_feed_shows_topic_decisions_instead_of_derived_ones():
    feed_ = DecisionFeed(clock=lambda: 't')
    feed_.decision_topics.add('/r')
    base = dict(namespace='/r', test='mann_whitney', threshold=0.1)
    feed_.status(SupervisorStatus(**base, checkpoints=1, evaluations=1, last_checkpoint=0))
    feed_.status(SupervisorStatus(**base, checkpoints=2, evaluations=2, last_checkpoint=1,
                                  last_min_rho=0.0))
    feed_.decision(DecisionRecord(namespace='/r', checkpoint=1, revert=True, target=0, argmin=0,
                                  min_rho=0.0, compared=1, test='mann_whitney', threshold=0.1,
                                  mean=1.0, returns=20, reason='rho 0 < 0.1 against checkpoint 0'))
    assert feed_.events == [
        't /r: supervised, 1 checkpoints, 0 reverts, test mann_whitney threshold 0.1',
        't /r: decision on checkpoint 1: min rho 0 vs threshold 0.1 -> REVERT to checkpoint 0 '
        '(rho 0 < 0.1 against checkpoint 0)',
    ]


def test_decision_feed_turns_status_changes_into_decisions():
    feed_ = DecisionFeed(clock=lambda: 't')
    base = dict(namespace='/r', test='mann_whitney', threshold=0.1)
    feed_.status(SupervisorStatus(**base, checkpoints=1, evaluations=1, last_checkpoint=0))
    feed_.status(SupervisorStatus(**base, checkpoints=2, evaluations=2, last_checkpoint=1,
                                  last_min_rho=0.6))
    feed_.status(SupervisorStatus(**base, checkpoints=3, evaluations=3, last_checkpoint=2,
                                  last_min_rho=0.0, reverts=1, last_revert_target=0))
    feed_.status(SupervisorStatus(**base, checkpoints=3, evaluations=3, last_checkpoint=2,
                                  reverts=1, failed_reverts=1, level=2, message='gave up'),
                 {'last_problem': 'no response'})
    feed_.evaluation('/r', Evaluation(3, (1.0, 3.0)))
    assert feed_.events == [
        't /r: supervised, 1 checkpoints, 0 reverts, test mann_whitney threshold 0.1',
        't /r: decision on checkpoint 1: min rho 0.6 vs threshold 0.1 -> keep',
        't /r: decision on checkpoint 2: min rho 0 vs threshold 0.1 -> REVERT',
        't /r: revert to checkpoint 0 accepted by the trainer (1 so far)',
        't /r: revert FAILED (no response)',
        't /r: level ERROR: gave up',
        't /r: evaluation of checkpoint 3: mean 2.00 over 2 episodes',
    ]


def _decision(checkpoint, stamp, ns='/r'):
    return DecisionRecord(namespace=ns, checkpoint=checkpoint, revert=False, target=None,
                          argmin=None, min_rho=None, compared=0, test='mann_whitney',
                          threshold=0.1, mean=1.0, returns=2, reason='first', stamp=stamp)


def test_decision_feed_prints_a_backlog_at_its_own_times_in_time_order():
    # Transient-local backlogs arrive at once, decisions and evaluations from two
    # subscriptions in any order: held until quiet, then sorted, each at its own time.
    now, t0 = [0.0], 1.7e9
    feed_ = DecisionFeed(clock=lambda: 'now', settle_s=0.5, monotonic=lambda: now[0],
                         wall=lambda: t0 + 100)
    feed_.decision(_decision(1, t0 + 11), backlog=True)
    feed_.decision(_decision(0, t0 + 1), backlog=True)
    feed_.evaluation('/r', Evaluation(1, (1.0, 3.0)), backlog=True, stamp=t0 + 10)
    feed_.evaluation('/r', Evaluation(0, (1.0, 3.0)), backlog=True, stamp=t0 + 0.5)
    feed_.evaluation('/r', Evaluation(9, (1.0, 3.0)), backlog=True, stamp=None)
    feed_.evaluation('/r', Evaluation(2, (2.0, 2.0)))  # live, while the backlog is held
    assert feed_.drain(0) == ([], 0)  # not quiet yet
    now[0] = 0.6
    lines, position = feed_.drain(0)
    assert position == 6
    assert lines == [
        'earlier /r: evaluation of checkpoint 9: mean 2.00 over 2 episodes',
        f'{stamp_text(t0 + 0.5)} /r: evaluation of checkpoint 0: mean 2.00 over 2 episodes',
        f'{stamp_text(t0 + 1)} /r: decision on checkpoint 0: min rho - vs threshold 0.1 -> '
        'keep (first)',
        f'{stamp_text(t0 + 10)} /r: evaluation of checkpoint 1: mean 2.00 over 2 episodes',
        f'{stamp_text(t0 + 11)} /r: decision on checkpoint 1: min rho - vs threshold 0.1 -> '
        'keep (first)',
        'now /r: evaluation of checkpoint 2: mean 2.00 over 2 episodes',
    ]
    feed_.evaluation('/r', Evaluation(3, (2.0, 2.0)))  # live, nothing held: at once
    assert feed_.drain(position) == (['now /r: evaluation of checkpoint 3: mean 2.00 over 2 '
                                      'episodes'], 7)
    assert stamp_text(t0, now=t0 + 86400 * 3).startswith('20')  # another day: with its date


def test_a_backlog_from_one_topic_waits_for_the_other_a_bounded_time():
    # The evaluations' backlog (from the trainer) may arrive seconds before the decisions'
    # (from the supervisor, discovered later): held for the other side, up to pair_s.
    now, t0 = [0.0], 1.7e9
    feed_ = DecisionFeed(clock=lambda: 'now', settle_s=0.5, pair_s=5.0,
                         monotonic=lambda: now[0], wall=lambda: t0 + 100)
    feed_.decision_topics.update({'/r', '/u'})
    feed_.evaluation('/r', Evaluation(0, (1.0, 3.0)), backlog=True, stamp=t0 + 0.5)
    feed_.evaluation('/r', Evaluation(1, (1.0, 3.0)), backlog=True, stamp=t0 + 10)
    now[0] = 3.0
    assert feed_.drain(0) == ([], 0)  # quiet, but the decisions have not come yet
    feed_.decision(_decision(0, t0 + 1), backlog=True)
    now[0] = 3.2
    assert feed_.drain(0) == ([], 0)  # both sides now, not quiet yet
    now[0] = 3.7
    lines, position = feed_.drain(0)
    assert [line.split()[3] for line in lines] == ['evaluation', 'decision', 'evaluation']
    # A namespace whose supervisor never answers (no decisions): printed after pair_s.
    feed_.evaluation('/u', Evaluation(0, (1.0,)), backlog=True, stamp=t0 + 2)
    now[0] = 8.0
    assert feed_.drain(position) == ([], position)
    now[0] = 8.8
    assert len(feed_.drain(position)[0]) == 1
    # Without its decisions watched, a namespace's backlog is printed once quiet.
    plain = DecisionFeed(clock=lambda: 'now', settle_s=0.5, monotonic=lambda: now[0])
    plain.evaluation('/r', Evaluation(0, (1.0,)), backlog=True, stamp=t0)
    now[0] = 9.4
    assert len(plain.drain(0)[0]) == 1


def test_decision_feed_keeps_printing_past_its_keep_limit():
    feed_ = DecisionFeed(clock=lambda: 't', keep=3)
    for i in range(5):
        feed_.evaluation('/r', Evaluation(i, (1.0,)))
    assert len(feed_.events) == 3
    lines, position = feed_.drain(3)
    assert position == 5 and [line.split()[5] for line in lines] == ['3:', '4:']


def test_decision_feed_says_a_manual_revert_apart_from_the_supervisors():
    feed_ = DecisionFeed(clock=lambda: 't')
    feed_.decision_topics.add('/r')
    base = dict(namespace='/r', test='mann_whitney', threshold=0.1, last_checkpoint=3)
    feed_.status(SupervisorStatus(**base, reverts=1, last_revert_target=0),
                 {'manual_reverts': '0'})
    feed_.status(SupervisorStatus(**base, reverts=2, last_revert_target=0),
                 {'manual_reverts': '1'})
    assert feed_.events[1:] == ['t /r: manual revert applied by the trainer, reported with '
                                'checkpoint 3 (2 reverts so far, 1 manual)']


def test_actor_tensors_take_the_actor_module_without_its_prefix():
    tensors = {'actor/net.0.weight': np.ones(2), 'actor_target/net.0.weight': np.zeros(2),
               'actor_optimizer/json': np.zeros(3, np.uint8), 'td3/n_updates': np.zeros(1)}
    module, state = cli_export.actor_tensors(tensors)
    assert module == 'actor' and list(state) == ['net.0.weight']
    assert cli_export.actor_tensors({'policy/mu.weight': np.ones(1)})[0] == 'policy'
    with pytest.raises(CliError, match='has: critic'):
        cli_export.actor_tensors({'critic/w': np.ones(1)})


def test_schema_text_is_the_msg_with_its_dependencies_as_rosbag2_writes_it():
    assert dependencies('std_msgs', 'MultiArrayLayout layout\nfloat64[] data\n'
                        'builtin_interfaces/Time stamp # c\nstring<=5 s\nint32 X=3\n') == [
        'std_msgs/msg/MultiArrayLayout', 'builtin_interfaces/msg/Time']
    text = message_definition('std_msgs/msg/Float64MultiArray')
    sections = text.split('=' * 80 + '\n')
    assert sections[0].rstrip().splitlines()[-1].split()[:2] == ['float64[]', 'data']
    assert [s.splitlines()[0] for s in sections[1:]] == ['MSG: std_msgs/MultiArrayLayout',
                                                         'MSG: std_msgs/MultiArrayDimension']


def test_every_subcommand_has_help():
    for command in ('status', 'watch', 'revert', 'history', 'export', 'record'):
        out = subprocess.run([CTRLZ, command, '--help'], capture_output=True, text=True,
                             timeout=60)
        assert out.returncode == 0 and f'usage: ctrlz {command}' in out.stdout
        assert '``' not in out.stdout  # reST markup of the docstrings, taken out


def test_help_into_a_closed_pipe_exits_quietly(domain_id):
    for args in ((), ('status',), ('watch',), ('revert',), ('history',), ('export',),
                 ('record',)):
        out = ctrlz_into_a_closed_pipe(domain_id, *args, '--help')
        assert out.returncode == 0 and out.stderr == '', (args, out.stderr)


# -- against real nodes -----------------------------------------------------------------------























@pytest.mark.parametrize('algo', ['td3', 'reinforce'])
def test_exported_actor_loads_into_the_trainers_own_network(tmp_path, algo):
    # A real learner's checkpoint, as the trainer encodes it and the supervisor stores it.
    import gymnasium as gym
    import torch
    from agent_node.config import TrainerConfig
    from agent_node.learner import make_learner
    from agent_node.networks import Actor, GaussianPolicy
    from ctrlz_ros.cli.main import main
    from ctrlz_ros.core.store import HistoryStore
    from safetensors.torch import load_file

    env = gym.make('InvertedPendulum-v5')
    config = TrainerConfig(algo=algo, hidden=(8, 8), reinforce_hidden=(8, 8))
    learner = make_learner(config, env.observation_space, env.action_space)
    blob = encode_checkpoint(learner.state_tensors(), CheckpointMeta(0, 'run', 0, algo))
    HistoryStore(tmp_path / 'store').save_checkpoint('/e1', 0, blob)
    assert main(['export', '--store', str(tmp_path / 'store'), '/e1', '0',
                 str(tmp_path / 'actor.safetensors')]) == 0
    low, high = env.action_space.low, env.action_space.high
    obs = torch.randn(5, env.observation_space.shape[0])
    if algo == 'td3':
        fresh, original = Actor(4, 1, (8, 8), low, high), learner.agent.actor
    else:
        fresh = GaussianPolicy(4, 1, (8, 8), low, high, config.reinforce_log_std)
        original = learner.policy
    fresh.load_state_dict(load_file(tmp_path / 'actor.safetensors'), strict=True)
    with torch.no_grad():
        if algo == 'td3':
            assert torch.equal(fresh(obs), original(obs))
        else:
            assert all(torch.equal(a, b) for a, b in zip(fresh.state_dict().values(),
                                                         original.state_dict().values()))
