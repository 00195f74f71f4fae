"""The ``ctrlz`` operator CLI: its pure parts, then every subcommand against real nodes.

Each subcommand runs as the console script (``.venv/bin/ctrlz``), in the test's own domain,
against the real supervisor process and a stand-in trainer in the test process.
"""

import os
from pathlib import Path
import shutil
import signal
import subprocess
import sys
import time

from ctrlz_msgs_py import names
from ctrlz_msgs_py.codec import CheckpointMeta, encode_checkpoint
from ctrlz_msgs_py.convert import checkpoint_to_msg, episode_return_to_msg, evaluation_to_msg
from ctrlz_msgs_py.diagnostics import decision_from_msg
from ctrlz_msgs_py.qos import DECISION_QOS, EPISODE_RETURN_QOS
from ctrlz_msgs_py.records import DecisionRecord, EpisodeReturn, Evaluation, SupervisorStatus
from ctrlz_ros.cli import export as cli_export
from ctrlz_ros.cli import CliError
from ctrlz_ros.cli.record import dependencies, message_definition
from ctrlz_ros.cli.status import render
from ctrlz_ros.cli.watch import DecisionFeed, stamp_text
from diagnostic_msgs.msg import DiagnosticStatus
from experiments.launch import node_argv
import numpy as np
import pytest
from std_msgs.msg import Float64, Float64MultiArray

from conftest import ros_env, wait_for
from standin import DiagnosticsListener, StandInTrainer
from test_supervisor_ros import feed, start, until_status
from test_trainer_ros import params, SMALL

# The venv's console script (pip route), else the one on PATH (a sourced colcon workspace).
CTRLZ = str(Path(sys.executable).parent / 'ctrlz')
if not Path(CTRLZ).exists():
    CTRLZ = shutil.which('ctrlz') or CTRLZ
GOOD = [100.0 + i for i in range(10)]
BAD = [1.0 + 0.1 * i for i in range(10)]


def ctrlz(domain, *args, timeout=60):
    return subprocess.run([CTRLZ, *map(str, args)], env=ros_env(domain), capture_output=True,
                          text=True, timeout=timeout)


def ctrlz_into_a_closed_pipe(domain, *args):
    """Run ``ctrlz args | head`` where head has already gone: every write fails (EPIPE)."""
    read, write = os.pipe()
    os.close(read)
    try:
        return subprocess.run([CTRLZ, *map(str, args)], env=ros_env(domain), stdout=write,
                              stderr=subprocess.PIPE, text=True, timeout=60)
    finally:
        os.close(write)


# -- pure parts -------------------------------------------------------------------------------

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



@pytest.mark.ros
def test_status_and_watch_say_clearly_when_no_supervisor_answers(domain_id):
    for args in (('status', '--timeout', '1'), ('watch', '--plain', '--timeout', '1')):
        out = ctrlz(domain_id, *args)
        assert out.returncode == 3
        assert 'no ctrlz supervisor published on /diagnostics within 1 s' in out.stderr
        assert f'ROS_DOMAIN_ID={domain_id}' in out.stderr and 'Traceback' not in out.stderr


@pytest.mark.ros
def test_record_says_when_nothing_arrives_and_still_writes_a_valid_file(domain_id, tmp_path):
    from mcap.reader import make_reader
    path = tmp_path / 'empty.mcap'
    out = ctrlz(domain_id, 'record', path, '/none', '--duration', '2.5', '--timeout', '1')
    assert out.returncode == 0, out.stderr
    assert 'nothing received in 1 s' in out.stderr and f'ROS_DOMAIN_ID={domain_id}' in out.stderr
    with open(path, 'rb') as f:
        summary = make_reader(f).get_summary()
    assert summary.statistics.message_count == 0
    assert {c.topic for c in summary.channels.values()} == {
        '/diagnostics', '/none/ctrlz/evaluation', '/none/ctrlz/episode_return',
        '/none/ctrlz/decision'}
    bad = ctrlz(domain_id, 'record', tmp_path / 'x.bag')
    assert bad.returncode == 1 and 'must end in .mcap' in bad.stderr


@pytest.mark.ros
def test_status_shows_the_supervised_trainers(processes, ros_context):
    sup = start(processes, ros_context.domain_id, 'trainers:=["/c1", "/c2"]')
    node = ros_context.node('cli_status')
    trainer = StandInTrainer(node, '/c1')
    diag = DiagnosticsListener(node)
    wait_for(trainer.subscribed, 30, 'the supervisor subscribed', proc=sup)
    feed(trainer, diag, sup, 0, GOOD)
    feed(trainer, diag, sup, 1, GOOD)
    out = ctrlz(ros_context.domain_id, 'status')
    assert out.returncode == 0, out.stderr
    rows = {line.split()[0]: line.split() for line in out.stdout.splitlines()[1:]}
    assert set(rows) == {'/c1', '/c2'}
    assert rows['/c1'][1:5] == ['OK', '2', '1', '1'] and rows['/c2'][2] == '0'


@pytest.mark.ros
def test_watch_shows_evaluations_and_the_revert_decision(processes, ros_context, tmp_path):
    domain = ros_context.domain_id
    sup = start(processes, domain, 'trainers:=["/w1"]', 'threshold:=0.2')
    node = ros_context.node('cli_watch')
    trainer = StandInTrainer(node, '/w1')
    diag = DiagnosticsListener(node)
    wait_for(trainer.subscribed, 30, 'the supervisor subscribed', proc=sup)
    watch = processes([CTRLZ, 'watch', '--plain', '/w1'], domain, name='watch')
    wait_for(lambda: '/w1: supervised' in watch.output(), 30, 'watch started', proc=watch)
    wait_for(lambda: trainer.evaluation_pub.get_subscription_count() >= 2, 30,
             'watch subscribed to evaluations', proc=watch)
    feed(trainer, diag, sup, 0, GOOD)
    feed(trainer, diag, sup, 1, BAD)  # collapse: min rho 0 < 0.2, revert to 0
    wait_for(lambda: trainer.reverts(), 30, 'the revert call', proc=sup)
    wait_for(lambda: 'revert to checkpoint 0 accepted' in watch.output(), 30,
             'the revert in the watch view', proc=watch)
    out = watch.output()
    assert '/w1: evaluation of checkpoint 1: mean 1.45 over 10 episodes' in out
    # From the decision topic, with the supervisor's reason, once (not again from diagnostics).
    assert out.count('decision on checkpoint 1: min rho 0 vs threshold 0.2 -> REVERT to '
                     'checkpoint 0 (rho 0 < 0.2 against checkpoint 0') == 1, out
    assert out.count('decision on checkpoint 0:') == 1, out
    assert watch.stop(signal.SIGINT) == 0 and 'Traceback' not in watch.output()


@pytest.mark.ros
def test_watch_prints_the_backlog_at_its_own_times_in_order(processes, ros_context):
    domain = ros_context.domain_id
    sup = start(processes, domain, 'trainers:=["/w2"]', 'threshold:=0.2')
    node = ros_context.node('cli_backlog')
    trainer = StandInTrainer(node, '/w2')
    diag = DiagnosticsListener(node)
    decisions = {}
    node.create_subscription(DiagnosticStatus, names.decision_topic('/w2'), lambda msg:
                             decisions.setdefault(decision_from_msg(msg).checkpoint,
                                                  decision_from_msg(msg)), DECISION_QOS)
    wait_for(trainer.subscribed, 30, 'the supervisor subscribed', proc=sup)
    for i in range(4):
        feed(trainer, diag, sup, i, GOOD if i != 2 else BAD)
    wait_for(lambda: len(decisions) == 4, 30, 'the four decisions', proc=sup)
    # The watch starts seconds after the last decision, so that a line stamped at arrival
    # shows another time than the message's own.
    last = max(d.stamp for d in decisions.values())
    wait_for(lambda: time.time() > last + 2.5, 10, 'two seconds past the last decision')
    started = time.time()
    watch = processes([CTRLZ, 'watch', '--plain', '/w2'], domain, name='watch')
    wait_for(lambda: all(f'decision on checkpoint {i}:' in watch.output() and
                         f'evaluation of checkpoint {i}:' in watch.output() for i in range(4)),
             60, 'the backlog in the watch view', proc=watch)
    assert watch.stop(signal.SIGINT) == 0
    out = watch.output()
    arrived = {stamp_text(started + s) for s in range(int(time.time() - started) + 2)}
    seen = []
    for line in out.splitlines():
        words = line.split()
        if len(words) > 5 and words[1] == '/w2:' and words[2] in ('evaluation', 'decision'):
            checkpoint = int(words[5].rstrip(':'))
            seen.append((checkpoint, words[2]))
            assert words[0] not in arrived, f'stamped at arrival: {line}\n{out}'
            if words[2] == 'decision':
                assert words[0] == stamp_text(decisions[checkpoint].stamp), line
    assert seen == [(i, kind) for i in range(4) for kind in ('evaluation', 'decision')], out


@pytest.mark.ros
def test_a_manual_revert_the_trainer_applied_counts_in_the_reverts_column(processes,
                                                                          ros_context):
    # The real trainer and supervisor; threshold 0: the supervisor itself never reverts.
    domain = ros_context.domain_id
    sup = start(processes, domain, 'trainers:=["/m1"]', 'threshold:=0.0')
    trainer = processes(node_argv('agent_node', 'trainer', '-r', '__ns:=/m1', *params(
        *SMALL, 'total_steps:=10000000')), domain, name='trainer')
    diag = DiagnosticsListener(ros_context.node('cli_manual'))
    until_status(diag, '/m1', lambda s: s.checkpoints >= 2, trainer, timeout=180,
                 what='two checkpoints')
    out = ctrlz(domain, 'revert', '/m1', 0)
    assert out.returncode == 0 and 'accepted' in out.stdout, out.stdout + out.stderr
    wait_for(lambda: 'revert applied: checkpoint 0 restored' in trainer.output(), 120,
             'the revert applied', proc=trainer)
    status = until_status(diag, '/m1', lambda s: s.reverts == 1, trainer, timeout=120,
                          what='the manual revert counted (with the next checkpoint)')
    assert dict(status.extra)['manual_reverts'] == '1'
    out = ctrlz(domain, 'status')
    row = next(line.split() for line in out.stdout.splitlines() if line.startswith('/m1 '))
    assert row[6] == '1', out.stdout  # REVERTS
    assert sup.alive()


@pytest.mark.ros
def test_revert_accepted_refused_and_unanswered(ros_context):
    domain = ros_context.domain_id
    node = ros_context.node('cli_revert')
    trainer = StandInTrainer(node, '/r1', refuse_first=1)
    out = ctrlz(domain, 'revert', '/r1', 3, '--reason', 'operator says so')
    assert out.returncode == 1 and 'refused: busy (scripted refusal)' in out.stderr
    out = ctrlz(domain, 'revert', 'r1', 3, '--reason', 'operator says so', '--sha256', 'ab' * 32)
    assert out.returncode == 0, out.stderr
    assert '/r1: revert to checkpoint 3 accepted: scheduled' in out.stdout
    call = trainer.reverts()[-1]
    assert (call.checkpoint_id, call.reason, call.sha256) == (3, 'operator says so', 'ab' * 32)
    out = ctrlz(domain, 'revert', '/nobody', 0, '--timeout', '1')
    assert out.returncode == 3 and 'no trainer serves /nobody/ctrlz/revert within 1 s' in out.stderr
    out = ctrlz(domain, 'revert', '/r1', -1)
    assert out.returncode == 2 and 'checkpoint_id must be >= 0' in out.stderr


def _checkpoint(checkpoint_id: int):
    rng = np.random.default_rng(checkpoint_id)
    tensors = {'actor/net.0.weight': rng.standard_normal((4, 3)).astype(np.float32),
               'actor/net.0.bias': rng.standard_normal(4).astype(np.float32),
               'actor_target/net.0.weight': np.zeros((4, 3), np.float32),
               'critic/net.0.weight': np.ones((2, 2), np.float32)}
    meta = CheckpointMeta(checkpoint_id, 'cli-run', 100 * checkpoint_id, 'td3',
                          extra={'config': '{"algo": "td3"}'})
    return tensors, encode_checkpoint(tensors, meta)


@pytest.mark.ros
def test_history_and_export_read_the_supervisors_store(processes, ros_context, tmp_path):
    import torch
    from safetensors.numpy import load_file, safe_open

    store = tmp_path / 'store'
    domain = ros_context.domain_id
    sup = start(processes, domain, 'trainers:=["/h1"]', 'threshold:=0.0', f'store_dir:={store}')
    node = ros_context.node('cli_store')
    # One run id for its evaluations and checkpoints, as a trainer has.
    trainer = StandInTrainer(node, '/h1', run_id='cli-run')
    diag = DiagnosticsListener(node)
    wait_for(trainer.subscribed, 30, 'the supervisor subscribed', proc=sup)
    published = {}
    for cid, returns in enumerate((GOOD, BAD, [50.0] * 5)):
        published[cid], blob = _checkpoint(cid)
        before = diag.get('/h1')
        count = 0 if before is None else before.evaluations
        trainer.checkpoint_pub.publish(checkpoint_to_msg(cid, blob))
        trainer.evaluate(cid, returns, weights=False)
        # Held is not yet on disk: pending_writes 0 in the same status says it is durable
        # (the store's writer batches its fsyncs), so the CLI's read finds it.
        wait_for(lambda: (s := diag.get('/h1')) is not None and s.evaluations > count
                 and int(dict(s.extra)['weights']) > cid
                 and dict(s.extra)['pending_writes'] == '0', 30, f'checkpoint {cid} stored',
                 proc=sup)

    out = ctrlz(domain, 'history', '/h1', '--store', store)
    assert out.returncode == 0, out.stderr
    rows = [line.split() for line in out.stdout.splitlines()[1:4]]
    assert [r[:4] for r in rows] == [['0', '104.5000', '10', '0'], ['1', '1.4500', '10', '0'],
                                     ['2', '50.0000', '5', '0']]
    assert rows[0][-1] == '*' and rows[1][-1] == 'yes'
    assert 'best mean: checkpoint 0' in out.stdout
    # `ctrlz history | head`, head gone: no BrokenPipeError traceback.
    piped = ctrlz_into_a_closed_pipe(domain, 'history', '/h1', '--store', store)
    assert piped.returncode == 0 and piped.stderr == '', piped.stderr

    out_file, pt_file = tmp_path / 'actor.safetensors', tmp_path / 'actor.pt'
    out = ctrlz(domain, 'export', '--store', store, '/h1', 2, out_file, '--pt', pt_file)
    assert out.returncode == 0, out.stderr
    exported = load_file(out_file)
    assert set(exported) == {'net.0.weight', 'net.0.bias'}
    for key, value in exported.items():
        assert np.array_equal(value, published[2][f'actor/{key}'])
    with safe_open(out_file, 'np') as f:
        metadata = f.metadata()
    assert metadata['ctrlz.checkpoint_id'] == '2' and metadata['ctrlz.module'] == 'actor'
    state = torch.load(pt_file, weights_only=True)
    assert np.array_equal(state['net.0.bias'].numpy(), published[2]['actor/net.0.bias'])

    missing = ctrlz(domain, 'export', '--store', store, '/h1', 9, out_file)
    assert missing.returncode == 1 and 'no stored weights for checkpoint 9 of /h1' in missing.stderr
    absent = ctrlz(domain, 'history', '/nope', '--store', store)
    assert absent.returncode == 1 and '/nope is not in the store' in absent.stderr
    assert '/h1' in absent.stderr
    nostore = ctrlz(domain, 'history', '/h1', '--store', tmp_path / 'none')
    assert nostore.returncode == 1 and 'no store at' in nostore.stderr


@pytest.mark.ros
def test_record_writes_mcap_that_decodes_to_what_was_published(processes, ros_context, tmp_path):
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory
    from rclpy.serialization import deserialize_message

    domain = ros_context.domain_id
    sup = start(processes, domain, 'trainers:=["/m1"]', 'threshold:=0.0')
    node = ros_context.node('cli_record')
    trainer = StandInTrainer(node, '/m1')
    returns_pub = node.create_publisher(Float64, names.episode_return_topic('/m1'),
                                        EPISODE_RETURN_QOS)
    diag = DiagnosticsListener(node)
    wait_for(trainer.subscribed, 30, 'the supervisor subscribed', proc=sup)
    path = tmp_path / 'run.mcap'
    rec = processes([CTRLZ, 'record', path, '/m1', '--checkpoints'], domain, name='record')
    wait_for(lambda: trainer.checkpoint_pub.get_subscription_count() >= 2
             and returns_pub.get_subscription_count() >= 1
             and node.count_subscribers(names.decision_topic('/m1')) >= 1, 30,
             'the recorder subscribed', proc=rec)
    sent_returns = [1.5, -2.25, 3.0]
    for value in sent_returns:
        returns_pub.publish(episode_return_to_msg(EpisodeReturn(value)))
    evaluations = [(0, GOOD), (1, [7.0, 8.0])]
    for cid, returns in evaluations:
        feed(trainer, diag, sup, cid, returns)
    sent = [evaluation_to_msg(Evaluation(cid, tuple(r), run_id=trainer.run_id))
            for cid, r in evaluations]
    wait_for(lambda: (s := diag.get('/m1')) is not None and s.evaluations == 2, 30, 'diagnostics')
    # Decisions are transient-local: a recorder that matched the supervisor late still gets them.
    wait_for(lambda: 'receiving /m1/ctrlz/decision' in rec.output(), 30, 'the decisions',
             proc=rec)
    # Two more /diagnostics rounds that count both evaluations, so the recorder holds one too.
    counted = []
    DiagnosticsListener(node, lambda status, _: status.evaluations == 2 and counted.append(1))
    wait_for(lambda: len(counted) >= 2, 30, 'two more /diagnostics rounds', proc=sup)
    assert rec.stop(signal.SIGINT) == 0, rec.output()
    assert '/m1/ctrlz/evaluation: 2' in rec.output()

    by_topic, raw, schemas = {}, {}, {}
    with open(path, 'rb') as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        for schema, channel, message, decoded in reader.iter_decoded_messages():
            assert schema.encoding == 'ros2msg' and channel.message_encoding == 'cdr'
            schemas[channel.topic] = schema.name
            by_topic.setdefault(channel.topic, []).append(decoded)
            raw.setdefault(channel.topic, []).append(message.data)
    assert schemas['/m1/ctrlz/evaluation'] == 'std_msgs/msg/Float64MultiArray'
    got = [(m.layout.dim[0].label, list(m.data)) for m in by_topic['/m1/ctrlz/evaluation']]
    assert got == [(f'checkpoint/{cid}', list(r)) for cid, r in evaluations]
    # The recorded bytes are the CDR the publisher sent: rclpy reads them back to the same
    # messages (byte equality would compare CDR alignment padding, which is unspecified).
    assert [deserialize_message(data, Float64MultiArray)
            for data in raw['/m1/ctrlz/evaluation']] == sent
    assert [m.data for m in by_topic['/m1/ctrlz/episode_return']] == sent_returns
    assert [m.layout.dim[0].label for m in by_topic['/m1/ctrlz/checkpoint']] == [
        'checkpoint/0', 'checkpoint/1']
    assert schemas['/m1/ctrlz/decision'] == 'diagnostic_msgs/msg/DiagnosticStatus'
    decisions = [decision_from_msg(deserialize_message(data, DiagnosticStatus))
                 for data in raw['/m1/ctrlz/decision']]
    assert [(d.namespace, d.checkpoint, d.revert, d.threshold) for d in decisions] == [
        ('/m1', 0, False, 0.0), ('/m1', 1, False, 0.0)]
    assert [m.message for m in by_topic['/m1/ctrlz/decision']] == [d.reason for d in decisions]
    statuses = [s for m in by_topic['/diagnostics'] for s in m.status]
    assert statuses and statuses[-1].name == 'ctrlz supervisor: /m1'
    assert {kv.key: kv.value for kv in statuses[-1].values}['evaluations'] == '2'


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
