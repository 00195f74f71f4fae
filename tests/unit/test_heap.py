"""freeze_heap: the supervisor moves its survivors out of the garbage collector's full passes
(:mod:`ctrlz_ros.core.heap`), and what it freezes stays bounded when its history is.

A real :class:`~ctrlz_ros.supervisor_node.SupervisorNode` in this process (its own context and
domain), fed through its evaluation subscription's callback, as ``benchmarks.bench_ingest``
does.
"""

import gc

from ctrlz_msgs_py.convert import evaluation_to_msg
from ctrlz_msgs_py.records import Evaluation
from ctrlz_ros.core.heap import freeze_survivors


def evaluation(i: int):
    return evaluation_to_msg(Evaluation(i, tuple(float(i + j) for j in range(20))))


def test_freeze_survivors_moves_what_is_alive_out_of_the_collected_generations():
    gc.unfreeze()
    try:
        kept = [[k] for k in range(1000)]  # tracked containers
        freeze_survivors()
        assert gc.get_freeze_count() >= len(kept)
        # The frozen objects are not in any generation a collection walks.
        assert not any(o is kept[0] for o in gc.get_objects())
    finally:
        gc.unfreeze()


def test_the_supervisor_freezes_at_start_and_each_round_and_stays_bounded(inprocess_supervisor):
    gc.unfreeze()
    node = inprocess_supervisor('/heap', history='best_k', k=5, threshold=0.0)
    assert gc.get_freeze_count() > 10_000  # start-up froze rclpy's and the node's objects
    callback = node._evaluation_callback('/heap')
    counts = []
    for i in range(1500):
        callback(evaluation(i))
        if i % 50 == 49:
            node._publish_diagnostics()  # a diagnostics round: the survivors move
            counts.append(gc.get_freeze_count())
    assert node._trainers['/heap'].current.status(0.0, 0.0).evaluations == 1500
    # 1,500 evaluations, best_k keeps 5 records: frozen objects that died were freed by
    # reference counting, and no cycle per evaluation piles up (counts[-1] after 1,000 more).
    assert counts[-1] - counts[9] < 300, counts


def test_freeze_heap_false_leaves_the_collector_as_cpython_has_it(inprocess_supervisor):
    gc.unfreeze()
    node = inprocess_supervisor('/heap', freeze_heap=False)
    node._publish_diagnostics()
    try:
        assert gc.get_freeze_count() == 0
    finally:
        gc.unfreeze()
