"""A burst of evaluations at the real supervisor with a store: each one decided, persisted and
counted exactly once, and the log not one line per evaluation (issue 8, item 5)."""

import signal

from ctrlz_msgs_py.convert import evaluation_to_msg
from ctrlz_msgs_py.records import Evaluation
from ctrlz_ros.core.decision_log import DECISIONS, read_decisions
from ctrlz_ros.core.journal import load_scope
from ctrlz_ros.core.store import HistoryStore

from conftest import wait_for
from standin import DiagnosticsListener, StandInTrainer
from test_supervisor_ros import start, until_status


BURST = 400


def test_a_burst_is_decided_persisted_and_counted_once(processes, ros_context, tmp_path):
    store = tmp_path / 'store'
    # threshold 0: never a revert, so every decision takes the same (info) path.
    sup = start(processes, ros_context.domain_id, 'trainers:=["/b1"]', f'store_dir:={store}',
                'threshold:=0.0')
    node = ros_context.node('standin')
    trainer = StandInTrainer(node, '/b1')
    diag = DiagnosticsListener(node)
    wait_for(trainer.subscribed, 30, 'supervisor subscriptions', proc=sup)
    msgs = [evaluation_to_msg(Evaluation(i, tuple(float(i + j) for j in range(20)),
                                         run_id='standin')) for i in range(BURST)]
    for msg in msgs:  # back to back: they arrive together, many per executor wake
        trainer.evaluation_pub.publish(msg)
    status = until_status(
        diag, '/b1', lambda s: s.evaluations + int(dict(s.extra)['missed_evaluations']) >= BURST
        and dict(s.extra)['pending_writes'] == '0', sup, timeout=120.0, what='burst settled')
    missed = int(dict(status.extra)['missed_evaluations'])
    # The log has a budget (10 lines per second): the lines left out are summed up once the
    # second is over, by the diagnostics timer (every decision is on file all the same).
    wait_for(lambda: 'evaluation lines left out' in sup.output(), 10, 'the summary line',
             proc=sup)
    assert status.evaluations + missed == BURST and status.dropped_messages == 0
    assert status.last_checkpoint == BURST - 1
    sup.stop(signal.SIGKILL)  # acknowledged as durable: nothing may depend on a clean exit

    records, _, problems, state = load_scope(HistoryStore(store).for_run('standin'), '/b1')
    assert problems == []
    ids = [r.checkpoint_id for r in records]
    assert len(ids) == status.evaluations == len(set(ids))
    assert state['evaluations'] == status.evaluations
    assert state['missed_evaluations'] == missed
    decided = [d.checkpoint for d in read_decisions(store / DECISIONS)]
    assert sorted(decided) == decided == ids  # one row each, in order, none twice
    lines = [line for line in sup.output().splitlines() if ' evaluated (' in line]
    assert len(lines) < BURST
