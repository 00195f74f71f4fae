"""The per-trainer supervision core, without ROS: decisions, weights, retries, persistence."""

from dataclasses import replace

from ctrlz_msgs_py.codec import CheckpointMeta, encode_checkpoint, verify_checkpoint
from ctrlz_msgs_py.records import Evaluation, LEVEL_ERROR, LEVEL_OK, LEVEL_WARN
import numpy as np
import pytest

from ctrlz_ros.core.store import HistoryStore
from ctrlz_ros.core.config import SupervisorConfig
from ctrlz_ros.core.supervision import Dropped, Supervision
from standin import tiny_checkpoint


def ev(cid, base, n=20):
    return Evaluation(cid, tuple(float(base + j) for j in range(n)))


def test_improvement_then_collapse_plans_one_revert_to_the_best():
    s = Supervision('/r1')
    for i in range(4):
        assert not s.on_evaluation(ev(i, 10 * i)).revert
    assert s.plan is None
    decision = s.on_evaluation(ev(4, -1000))
    assert decision.revert and decision.target_id == 3 and decision.min_rho == 0.0
    assert s.plan.target_id == 3 and s.plan.trigger_id == 4
    assert s.status().level == LEVEL_WARN


def test_ties_zero_reverts_on_an_identical_evaluation():
    # The paper's eq. (1): a plateau (identical evaluations) gives rho 0; ours gives 0.5.
    solved = Evaluation(0, (1000.0,) * 5)
    for ties, revert in (('half', False), ('zero', True)):
        s = Supervision('/r1', SupervisorConfig(ties=ties))
        s.on_evaluation(solved)
        assert s.on_evaluation(Evaluation(1, solved.returns)).revert is revert, ties


def test_replayed_evaluation_is_a_quiet_drop_and_a_changed_one_is_counted():
    s = Supervision('/r1')
    s.on_evaluation(ev(0, 0))
    with pytest.raises(Dropped) as replay:
        s.on_evaluation(ev(0, 0))
    assert replay.value.replay and s.dropped == 0
    with pytest.raises(Dropped) as changed:
        s.on_evaluation(ev(0, 5))
    assert not changed.value.replay and s.dropped == 1
    assert len(s.history) == 1 and s.evaluations == 1


def test_weights_before_or_after_their_evaluation_and_bad_weights():
    s = Supervision('/r1')
    assert s.on_checkpoint(0, tiny_checkpoint(0)) == 0  # ahead of its evaluation
    s.on_evaluation(ev(0, 0))
    s.on_evaluation(ev(1, 10))
    blob = tiny_checkpoint(1)
    s.on_checkpoint(1, blob)
    assert s.has_weights(0) and s.has_weights(1)
    assert s.checkpoint_bytes(1) == blob
    with pytest.raises(Dropped, match='label says 2'):
        s.on_checkpoint(2, tiny_checkpoint(3))
    with pytest.raises(Dropped, match='truncated'):
        s.on_checkpoint(5, tiny_checkpoint(5)[:-1])
    with pytest.raises(Dropped) as replay:
        s.on_checkpoint(1, tiny_checkpoint(1))
    assert replay.value.replay
    s.on_evaluation(ev(3, 30))
    with pytest.raises(Dropped, match='not in the history'):
        s.on_checkpoint(2, tiny_checkpoint(2))  # never evaluated, older than the latest
    assert s.dropped == 3
    # Verified by the caller already (the node verifies once, to find the run): the same
    # checks of the id follow; nothing is hashed again.
    s.on_evaluation(ev(4, 40))
    four = tiny_checkpoint(4)
    assert s.on_checkpoint(4, four, verified=verify_checkpoint(four)) == 4
    assert s.checkpoint_bytes(4) == four
    with pytest.raises(Dropped, match='label says 6'):
        s.on_checkpoint(6, tiny_checkpoint(7), verified=verify_checkpoint(tiny_checkpoint(7)))


def test_early_weights_are_bounded():
    s = Supervision('/r1')
    for cid in range(20):
        s.on_checkpoint(cid, tiny_checkpoint(cid))
    assert sum(s.has_weights(c) for c in range(20)) == 8
    assert s.has_weights(19) and not s.has_weights(0)


def test_failed_revert_backs_off_exponentially_and_gives_up():
    s = Supervision('/r1', SupervisorConfig(revert_attempts=3, revert_backoff_s=1.0))
    s.on_evaluation(ev(0, 100))
    s.on_evaluation(ev(1, -100))
    assert s.due_revert(0.0) is s.plan
    s.revert_sent(0.0)
    assert s.due_revert(0.1) is None  # in flight
    assert s.revert_failed(0.5, 'trainer refused: busy')
    assert s.due_revert(1.4) is None and s.due_revert(1.5) is s.plan  # 1 s backoff
    assert s.revert_failed(1.5, 'service absent')  # failed before sending
    assert s.due_revert(3.4) is None and s.due_revert(3.5) is s.plan  # 2 s backoff
    s.revert_sent(3.5)
    assert not s.revert_failed(4.0, 'no response')
    assert s.plan is None and s.failed_reverts == 1 and s.reverts == 0
    status = s.status()
    assert status.level == LEVEL_ERROR and 'gave up' in status.message


def test_newer_evaluation_supersedes_a_plan_not_yet_sent():
    s = Supervision('/r1')
    s.on_evaluation(ev(0, 100))
    s.on_evaluation(ev(1, -100))
    assert s.plan is not None
    s.on_evaluation(ev(2, 200))  # the trainer got better on its own
    assert s.plan is None
    s.on_evaluation(ev(3, -300))
    assert s.plan.target_id == 2
    s.revert_sent(0.0)
    s.revert_succeeded()
    assert s.reverts == 1 and s.last_revert_target == 2 and s.status().level == LEVEL_OK


def test_stale_trainer_is_flagged():
    s = Supervision('/r1')
    s.on_evaluation(ev(0, 0), stamp=10.0)
    assert s.status(now=20.0, stale_after_s=30.0).level == LEVEL_OK
    status = s.status(now=100.0, stale_after_s=30.0)
    assert status.level == LEVEL_WARN and 'no evaluation for 90 s' in status.message


def test_persisted_history_and_counters_survive_a_restart(tmp_path):
    store = HistoryStore(tmp_path)
    s = Supervision('/r1', store=store)
    blobs = [tiny_checkpoint(i) for i in range(3)]
    for i in range(3):
        s.on_evaluation(ev(i, 10 * i))
        s.on_checkpoint(i, blobs[i])
    s.on_evaluation(ev(3, -100))
    s.revert_sent(0.0)
    s.revert_succeeded()
    again = Supervision('/r1', store=HistoryStore(tmp_path))
    assert again.history.ids() == [0, 1, 2, 3]
    assert again.reverts == 1 and again.evaluations == 4 and again.last_revert_target == 2
    assert all(again.has_weights(i) for i in range(3)) and not again.has_weights(3)
    assert again.checkpoint_bytes(2) == blobs[2]
    with pytest.raises(Dropped, match='already added'):
        again.on_evaluation(ev(1, 999))
    assert again.on_evaluation(ev(4, 25)).revert is False


def test_best_k_evicts_weights_from_memory_and_disk(tmp_path):
    store = HistoryStore(tmp_path)
    s = Supervision('/r1', SupervisorConfig(history='best_k', k=2), store=store)
    for i, base in enumerate([50, 10, 60, 70]):
        s.on_evaluation(ev(i, base))
        s.on_checkpoint(i, tiny_checkpoint(i))
    assert s.history.ids() == [2, 3]
    assert not store.has_checkpoint('/r1', 0) and not store.has_checkpoint('/r1', 1)
    assert store.has_checkpoint('/r1', 3) and not s.has_weights(1)


def test_an_id_evicted_before_a_restart_stays_refused(tmp_path):
    s = Supervision('/r1', SupervisorConfig(history='best_k', k=1), store=HistoryStore(tmp_path))
    s.on_evaluation(ev(0, 100))
    s.on_evaluation(ev(1, 0))  # the worse one is evicted at once
    assert s.history.ids() == [0]
    again = Supervision('/r1', SupervisorConfig(history='best_k', k=1),
                        store=HistoryStore(tmp_path))
    with pytest.raises(Dropped):
        again.on_evaluation(ev(1, 50))
    assert again.history.ids() == [0] and again.history.last_id == 1


def test_reevaluation_is_pooled_once_and_dilutes_a_lucky_checkpoint(tmp_path):
    s = Supervision('/r1', store=HistoryStore(tmp_path))
    s.on_evaluation(ev(0, 0))
    s.on_evaluation(ev(1, 100))            # lucky
    s.on_evaluation(ev(2, 10))
    plan = s.plan
    record = s.on_reevaluation(Evaluation(1, tuple(float(j) for j in range(20)), reevaluation=1))
    assert record.returns.size == 40 and record.reevaluations == 1 and s.reevaluations == 1
    assert s.history.get(1).mean == pytest.approx((109.5 + 9.5) / 2)
    assert s.evaluations == 3 and s.plan is plan  # no test on a re-evaluation
    with pytest.raises(Dropped) as replay:       # transient-local replay
        s.on_reevaluation(Evaluation(1, (1.0,), reevaluation=1))
    assert replay.value.replay and s.dropped == 0
    with pytest.raises(Dropped) as unknown:
        s.on_reevaluation(Evaluation(7, (1.0,), reevaluation=1))
    assert not unknown.value.replay and s.dropped == 1
    with pytest.raises(Dropped):                 # a re-evaluation is not a new checkpoint
        s.on_evaluation(Evaluation(3, (1.0,), reevaluation=1))
    # persisted: a restarted supervisor has the pooled record and the counter
    again = Supervision('/r1', store=HistoryStore(tmp_path))
    assert again.history.get(1) == s.history.get(1) and again.reevaluations == 1
    with pytest.raises(Dropped) as replay:
        again.on_reevaluation(Evaluation(1, (1.0,), reevaluation=1))
    assert replay.value.replay


def test_a_sent_revert_stays_until_answered_so_the_counts_agree():
    # The trainer counts every revert it applies; so must the supervisor: a plan once sent is
    # neither superseded nor replaced by newer evaluations until the trainer answers.
    s = Supervision('/r1')
    for cid in range(3):
        s.on_evaluation(ev(cid, 100 * cid))
    s.on_evaluation(ev(3, -1000))
    first = s.plan
    s.revert_sent(1.0)
    s.on_evaluation(ev(4, -2000))  # would revert too
    s.on_evaluation(ev(5, 500))  # would supersede an unsent plan
    assert s.plan is first and first.trigger_id == 3
    s.revert_succeeded()
    assert s.reverts == 1 and s.plan is None
    # Unsent, it gives way to the newer evaluation.
    s.on_evaluation(ev(6, -3000))
    assert s.plan is not None and s.plan.trigger_id == 6
    s.on_evaluation(ev(7, 900))
    assert s.plan is None
    # A plan a newer decision did replace in flight (an older supervisor's) counts if applied.
    s.on_evaluation(ev(8, -4000))
    old = s.plan
    s.plan = None
    s.revert_accepted(old)
    assert s.reverts == 2


def revert_to_target(s):
    """Send and accept the planned revert; :return: its target."""
    target = s.plan.target_id
    s.revert_sent(0.0)
    s.revert_succeeded()
    return target


def test_the_revert_cap_retires_a_checkpoint_and_sends_the_next_collapse_elsewhere():
    s = Supervision('/r1', SupervisorConfig(max_reverts_per_checkpoint=2))
    s.on_evaluation(ev(0, 50))
    s.on_evaluation(ev(1, 100))  # the best
    targets = []
    for cid in range(2, 6):
        s.on_evaluation(ev(cid, -100))  # a collapse after each revert
        targets.append(revert_to_target(s))
    assert targets == [1, 1, 0, 0]
    assert s.reverts_to == {1: 2, 0: 2} and s.retired() == {0, 1}
    decision = s.on_evaluation(ev(6, -100))
    assert not decision.revert and s.plan is None
    assert decision.reason == 'min rho 0.5 >= 0.1 (against checkpoint 5, of 4 compared); 2 retired'
    assert dict(s.status().extra)['retired_checkpoints'] == '2'


def test_without_a_cap_every_collapse_goes_to_the_luckiest_checkpoint():
    s = Supervision('/r1')  # max_reverts_per_checkpoint=0: the paper's rule
    s.on_evaluation(ev(0, 50))
    s.on_evaluation(ev(1, 100))
    for cid in range(2, 12):
        s.on_evaluation(ev(cid, -100))
        assert revert_to_target(s) == 1
    assert s.reverts_to == {1: 10} and s.retired() == frozenset()


def test_a_cap_set_at_run_time_applies_from_the_next_evaluation():
    s = Supervision('/r1')
    s.on_evaluation(ev(0, 50))
    s.on_evaluation(ev(1, 100))
    for cid in range(2, 5):
        s.on_evaluation(ev(cid, -100))
        revert_to_target(s)
    s.config = replace(s.config, max_reverts_per_checkpoint=3)  # as `ros2 param set` does
    assert s.on_evaluation(ev(5, -100)).target_id == 0


def test_revert_counts_survive_a_restart_and_bad_journal_counts_are_ignored(tmp_path):
    s = Supervision('/r1', SupervisorConfig(max_reverts_per_checkpoint=1),
                    store=HistoryStore(tmp_path))
    s.on_evaluation(ev(0, 50))
    s.on_evaluation(ev(1, 100))
    s.on_evaluation(ev(2, -100))
    assert revert_to_target(s) == 1
    s.writer.flush()
    again = Supervision('/r1', SupervisorConfig(max_reverts_per_checkpoint=1),
                        store=HistoryStore(tmp_path))
    assert again.reverts_to == {1: 1} and again.retired() == {1}
    assert again.on_evaluation(ev(3, -100)).target_id == 0
    # The journal is ours, but a damaged count must not stop a restart or invent a retirement.
    from ctrlz_ros.core.reverting import reverts_to_from_state
    assert reverts_to_from_state({'1': 2, 'x': 3, '0': -1, '2': True, '99': 4, '3': 'a'},
                                 again.history) == {1: 2}
    assert reverts_to_from_state(['1'], again.history) == {}


def test_the_env_step_of_the_checkpoints_metadata_is_in_the_record_and_the_journal(tmp_path):
    # Evaluations carry no env step on the wire; the weights before them do (ctrlz.env_step).
    s = Supervision('/r1', store=HistoryStore(tmp_path))
    for i in range(2):
        s.on_checkpoint(i, tiny_checkpoint(i))  # tiny_checkpoint: env step 1000 * id
        s.on_evaluation(ev(i, 10 * i))
    s.on_evaluation(ev(2, 30))  # no weights came first: unknown, as before
    assert [s.history.get(i).env_step for i in range(3)] == [0, 1000, None]
    again = Supervision('/r1', store=HistoryStore(tmp_path))
    assert [again.history.get(i).env_step for i in range(3)] == [0, 1000, None]


def _with_manual_reverts(cid, manual):
    return encode_checkpoint({'w': np.full(4, float(cid), np.float32)},
                             CheckpointMeta(cid, 'standin', 10 * cid, 'standin',
                                            extra={'manual_reverts': manual}))


def test_manual_reverts_the_trainer_reports_count_among_the_reverts(tmp_path):
    # A ctrlz revert goes to the trainer, not through the supervisor: the trainer counts the
    # ones it applied (manual_reverts in each checkpoint's metadata), the supervisor adds them.
    s = Supervision('/r1', store=HistoryStore(tmp_path))
    s.on_evaluation(ev(0, 50))
    s.on_evaluation(ev(1, 100))
    s.on_evaluation(ev(2, -100))
    assert revert_to_target(s) == 1
    s.on_checkpoint(3, _with_manual_reverts(3, '2'))
    s.on_evaluation(ev(3, 100))
    status = s.status()
    assert status.reverts == 3 and dict(status.extra)['manual_reverts'] == '2'
    for cid, bad in enumerate(('x', '\u00b2', '9' * 30, '1'), 4):  # garbage or lower: kept
        s.on_checkpoint(cid, _with_manual_reverts(cid, bad))
    assert s.status().reverts == 3
    s.writer.flush()
    assert Supervision('/r1', store=HistoryStore(tmp_path)).status().reverts == 3


def test_a_run_the_trainer_said_finished_is_ok_when_gone_or_quiet():
    s = Supervision('/r1')
    s.on_evaluation(ev(0, 50))
    assert s.status(publisher_gone=True).level == LEVEL_WARN  # gone without a word
    s.finish('budget of 1000 steps reached', last_checkpoint=0)
    for status in (s.status(publisher_gone=True), s.status(now=1e9, stale_after_s=30)):
        assert status.level == LEVEL_OK
        assert status.message.startswith('finished: budget of 1000 steps reached (last '
                                         'checkpoint 0); checkpoint 0:')


def test_a_revert_still_planned_when_the_run_finishes_is_dropped():
    s = Supervision('/r1')
    for i, base in enumerate((50, 100, -100)):
        s.on_evaluation(ev(i, base))
    assert s.plan is not None
    s.finish('budget reached')
    assert s.plan is None and s.status().level == LEVEL_OK
    assert 'not applied: the run finished first' in s.last_problem


def test_max_history_bounds_all_and_the_paper_preset_lifts_the_bound(caplog, tmp_path):
    s = Supervision('/r1', SupervisorConfig(max_history=3), store=HistoryStore(tmp_path))
    with caplog.at_level('WARNING', logger='ctrlz_ros.core.supervision'):
        for cid, base in enumerate((50, 10, 60, 70, 80)):
            s.on_evaluation(ev(cid, base))
    assert s.history.ids() == [2, 3, 4]  # 10, then 50: the lowest means left the test
    assert dict(s.status().extra)['history_bounded_out'] == '2'
    said = [r for r in caplog.records if 'max_history 3' in r.getMessage()]
    assert len(said) == 1  # once, not per evaluation
    s.writer.flush()
    again = Supervision('/r1', SupervisorConfig(max_history=3), store=HistoryStore(tmp_path))
    assert again.history.ids() == [2, 3, 4] and again.history.max_records == 3
    paper = SupervisorConfig.from_dict({'preset': 'paper'})
    assert paper.max_history == 0
    assert Supervision('/r2', paper).history.max_records is None
    assert Supervision('/r3').history.max_records == SupervisorConfig().max_history > 0
