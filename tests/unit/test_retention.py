"""The trainer side of a revert shared by every trainer: RevertTargets."""

import threading

import pytest

from ctrlz_msgs_py.retention import LocalCheckpoint, RevertTargets


def entry(cid, mean=0.0):
    return LocalCheckpoint(cid, b'blob%d' % cid, f'{cid:064x}', mean, 100 * cid)


def test_requests_schedule_replace_and_are_idempotent():
    t = RevertTargets(10)
    for i in range(3):
        t.add(entry(i, mean=i))
    assert t.request(1) == (True, 'revert to checkpoint 1 scheduled for the next episode boundary')
    assert t.request(1) == (True, 'revert to checkpoint 1 is already scheduled')
    ok, why = t.request(2, reason='collapse')
    assert ok and why.endswith('(replaces the pending revert to 1)') and t.pending == 2
    # A manual revert that the supervisor's request replaces is named with its reason.
    assert t.request(0, reason='manual revert (ctrlz revert)')[0]
    ok, why = t.request(2, reason='collapse', trigger_id=5)
    assert ok and why.endswith('(replaces the pending revert to 0, requested because: manual '
                               'revert (ctrlz revert))')
    taken, reason = t.take()
    assert (taken.checkpoint_id, reason, t.pending, t.take()) == (2, 'collapse', None, None)
    t.restored(2)
    assert t.request(2) == (True, 'checkpoint 2 is already restored') and t.pending is None
    t.add(entry(3))  # a newer checkpoint: asking for 2 again is a new revert
    assert t.request(2)[0] and t.pending == 2


def test_bad_requests_are_refused_with_a_reason():
    t = RevertTargets(10)
    t.add(entry(0))
    assert t.request(5) == (False, 'unknown checkpoint 5; local checkpoints: 0')
    ok, why = t.request(0, sha256='f' * 64)
    assert not ok and 'sha256 mismatch' in why
    assert t.request(0, sha256=entry(0).sha256)[0]
    for bad in (True, 1.0, '0', None):
        ok, why = t.request(bad)
        assert not ok and 'must be an integer' in why
    t.close()
    assert t.request(0) == (False, 'training has finished') and t.pending is None


def test_bounded_and_thread_safe():
    t = RevertTargets(3)
    for i in range(10):
        t.add(entry(i, mean=-i))  # later ones worse: the newest is kept anyway
    assert len(t) == 3 and [c for c in range(10) if t.get(c)] == [0, 1, 9]
    results = []

    def hammer(cid):
        for _ in range(200):
            results.append(t.request(cid)[0])

    threads = [threading.Thread(target=hammer, args=(c,)) for c in (0, 5, 9)]
    for th in threads:
        th.start()
    for th in threads:
        th.join()
    assert t.pending in (0, 9) and results.count(True) == 400  # 5 was evicted


@pytest.mark.parametrize('max_count', [0, -1])
def test_bad_bound(max_count):
    with pytest.raises(ValueError):
        RevertTargets(max_count)


def test_manual_reverts_count_those_restored_whose_request_named_no_trigger():
    t = RevertTargets(10)
    for i in range(3):
        t.add(entry(i))
    assert t.request(0, reason='manual revert (ctrlz revert)')[0]  # trigger -1: ctrlz revert
    t.take()
    t.restored(0)
    assert t.manual_reverts == 1
    assert t.request(1, trigger_id=4)[0]  # the supervisor's (it names its trigger)
    t.take()
    t.restored(1)
    assert t.manual_reverts == 1
    # A manual one replaced by the supervisor's before it was taken was never applied.
    assert t.request(2)[0] and t.request(0, trigger_id=5)[0]
    t.take()
    t.restored(0)
    assert t.manual_reverts == 1
    t.restored(2)  # a resume (restored, never taken) is not a revert
    assert t.manual_reverts == 1
