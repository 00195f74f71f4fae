"""The trainer's bounded wait for the supervisor's decision (ctrlz_msgs_py.awaiting), in one
process over DDS: a test node publishes decisions (well-formed, for other runs, or garbage) on
the trainer's decision topic, and the waiter ends, times out or stops waiting as documented."""

import threading
import time

from ctrlz_msgs_py import names
from ctrlz_msgs_py.awaiting import (
    DecisionWaiter, KEPT, MAX_MISSES, REVERT, SKIPPED, TIMEOUT,
)
from ctrlz_msgs_py.diagnostics import decision_to_msg
from ctrlz_msgs_py.qos import DECISION_QOS
from ctrlz_msgs_py.records import DecisionRecord
from diagnostic_msgs.msg import DiagnosticStatus, KeyValue
import pytest

from conftest import wait_for


RUN = 'td3-test-0001'


def _decision(checkpoint, revert=False, run_id=RUN):
    return decision_to_msg(DecisionRecord(
        namespace='/w', checkpoint=checkpoint, revert=revert, target=0 if revert else None,
        argmin=0, min_rho=0.1 if revert else 0.9, compared=1, test='mann_whitney',
        threshold=0.5, mean=1.0, returns=5, reason='test', run_id=run_id, stamp=time.time()))


@pytest.fixture
def waiter_and_supervisor(ros_context):
    scheduled = threading.Event()
    waiter = DecisionWaiter(ros_context.node('trainer', '/w'), '/w', scheduled.is_set)
    publisher = ros_context.node('supervisor').create_publisher(
        DiagnosticStatus, names.decision_topic('/w'), DECISION_QOS)
    wait_for(lambda: waiter.supervised, 30, 'the decision publisher matched')
    return waiter, publisher, scheduled


def test_no_supervisor_no_wait(ros_context):
    waiter = DecisionWaiter(ros_context.node('trainer', '/alone'), '/alone', lambda: False)
    began = time.monotonic()
    assert waiter.wait(RUN, 0, 5.0) == SKIPPED
    assert time.monotonic() - began < 1.0 and waiter.skipped == 1


def test_a_decision_ends_the_wait_and_one_that_came_first_counts(waiter_and_supervisor):
    waiter, publisher, _ = waiter_and_supervisor
    publisher.publish(_decision(1))
    wait_for(lambda: waiter.wait(RUN, 1, 0.05) == KEPT, 10, 'decision 1 seen')
    result, began = [], waiter.waits
    thread = threading.Thread(target=lambda: result.append(waiter.wait(RUN, 2, 10.0)))
    thread.start()
    wait_for(lambda: waiter.waits > began, 10, 'the wait for checkpoint 2 begun')
    time.sleep(0.2)  # a window in which the wait must not end, not a wait for a state
    assert not result  # still waiting: nothing about checkpoint 2 yet
    publisher.publish(_decision(2))
    thread.join(10.0)
    assert result == [KEPT]


def test_a_revert_decision_waits_for_the_revert_to_be_scheduled(waiter_and_supervisor):
    waiter, publisher, scheduled = waiter_and_supervisor
    publisher.publish(_decision(3, revert=True))
    wait_for(lambda: (RUN, 3) in waiter._decisions, 10, 'decision 3 received')
    result, began = [], waiter.waits
    thread = threading.Thread(target=lambda: result.append(waiter.wait(RUN, 3, 10.0)))
    thread.start()
    wait_for(lambda: waiter.waits > began, 10, 'the wait for checkpoint 3 begun')
    time.sleep(0.3)  # a window in which the wait must not end, not a wait for a state
    assert not result  # decided, but the request has not been scheduled
    scheduled.set()
    waiter.notify()
    thread.join(10.0)
    assert result == [REVERT]


def test_other_runs_and_garbage_do_not_end_a_wait_and_misses_switch_waiting_off(
        waiter_and_supervisor):
    waiter, publisher, _ = waiter_and_supervisor
    publisher.publish(_decision(4, run_id='another-run'))
    bad = DiagnosticStatus(name='ctrlz decision: /w', values=[KeyValue(key='checkpoint',
                                                                       value='x' * 1000)])
    publisher.publish(bad)
    wait_for(lambda: waiter.malformed == 1, 10, 'the malformed decision counted')
    for _ in range(MAX_MISSES):
        assert waiter.wait(RUN, 4, 0.1) == TIMEOUT
    # Switched off: no wait at all until a decision arrives again.
    began = time.monotonic()
    assert waiter.wait(RUN, 5, 5.0) == SKIPPED and time.monotonic() - began < 0.5
    publisher.publish(_decision(5))
    wait_for(lambda: waiter.wait(RUN, 5, 0.05) == KEPT, 10, 'waiting on again')


def test_a_stop_ends_the_wait(waiter_and_supervisor):
    waiter, _, _ = waiter_and_supervisor
    stop = threading.Event()
    threading.Timer(0.2, stop.set).start()
    began = time.monotonic()
    assert waiter.wait(RUN, 9, 10.0, stop) == SKIPPED
    assert time.monotonic() - began < 2.0
