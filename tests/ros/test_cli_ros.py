"""The ``ctrlz`` operator CLI: every subcommand against real nodes (its pure parts:
``tests/unit/test_cli.py``).

Each subcommand runs as the console script (``.venv/bin/ctrlz``), in the test's own domain,
against the real supervisor process and a stand-in trainer in the test process.
"""

import signal
import time

from ctrlz_msgs_py import names
from ctrlz_msgs_py.codec import CheckpointMeta, encode_checkpoint
from ctrlz_msgs_py.convert import checkpoint_to_msg, episode_return_to_msg, evaluation_to_msg
from ctrlz_msgs_py.diagnostics import decision_from_msg
from ctrlz_msgs_py.qos import DECISION_QOS, EPISODE_RETURN_QOS
from ctrlz_msgs_py.records import EpisodeReturn, Evaluation
from ctrlz_ros.cli.watch import stamp_text
from diagnostic_msgs.msg import DiagnosticStatus
from experiments.launch import node_argv
import numpy as np
from std_msgs.msg import Float64, Float64MultiArray

from cli_runner import CTRLZ, ctrlz, ctrlz_into_a_closed_pipe
from conftest import wait_for
from standin import DiagnosticsListener, StandInTrainer
from test_supervisor_ros import feed, start, until_status
from test_trainer_ros import params, SMALL

# the returns of an improving policy, and of a collapsed one
GOOD = [100.0 + i for i in range(10)]
BAD = [1.0 + 0.1 * i for i in range(10)]


def test_status_and_watch_say_clearly_when_no_supervisor_answers(domain_id):
    for args in (('status', '--timeout', '1'), ('watch', '--plain', '--timeout', '1')):
        out = ctrlz(domain_id, *args)
        assert out.returncode == 3
        assert 'no ctrlz supervisor published on /diagnostics within 1 s' in out.stderr
        assert f'ROS_DOMAIN_ID={domain_id}' in out.stderr and 'Traceback' not in out.stderr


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


