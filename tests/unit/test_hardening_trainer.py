"""Hardening (issue 8), the trainer's side: idempotent reverts, bounded revert logs."""

from test_learning_loop import make, small, step_until


def test_a_repeated_revert_request_changes_nothing():
    loop, rec = make(small(total_steps=200))
    step_until(loop, lambda: len(rec.evaluations) >= 2 and loop.phase == 'train')
    ok, reason = loop.request_revert(0, trigger_id=1)
    assert ok and 'scheduled' in reason and loop.reverts_accepted == 1
    # The same request again (a supervisor replaying after an outage): success, no change.
    ok, reason = loop.request_revert(0, trigger_id=1)
    assert ok and 'already handled' in reason and loop.reverts_accepted == 1
    ok, reason = loop.request_revert(0)  # untagged, for the checkpoint already scheduled
    assert ok and 'already scheduled' in reason and loop.reverts_accepted == 1
    step_until(loop, lambda: loop.reverts == 1)
    ok, reason = loop.request_revert(0, trigger_id=2)  # restored, nothing frozen since
    assert ok and 'already restored' in reason and loop.reverts_accepted == 1
    assert loop.pending_revert is None
    # A new evaluation later: a new revert to the same checkpoint is a new revert.
    frozen = loop.next_checkpoint_id
    step_until(loop, lambda: loop.next_checkpoint_id > frozen and loop.phase == 'train')
    ok, reason = loop.request_revert(0, trigger_id=10)
    assert ok and 'scheduled' in reason and loop.reverts_accepted == 2
    # An old trigger replayed (captured and resent) changes nothing.
    assert loop.request_revert(1, trigger_id=1)[0] and loop.reverts_accepted == 2
    loop.close()
