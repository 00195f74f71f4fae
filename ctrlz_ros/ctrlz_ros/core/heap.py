"""Keep the garbage collector's full passes off the evaluation path.

CPython's full (generation 2) collection walks every tracked object at once, with the GIL held.
A supervisor's heap is mostly objects that live as long as it does: rclpy's entities, and the
history (a record per checkpoint per trainer). With 1,000 trainers watched that heap is ~170,000
objects and one full pass stopped every callback for 76-170 ms (``benchmarks.bench_scale``
under load: the p99 of collapse -> revert). :func:`freeze_survivors` moves the survivors to
CPython's permanent generation, which no collection walks, so the passes left only ever see
what was allocated since the last round.

Cost: a reference cycle that is still alive at a freeze and becomes garbage later is never
reclaimed. Reference counting still frees everything else, frozen or not (a checkpoint evicted
from the history goes as before); the supervisor's steady state makes no such cycles
(``tests/unit/test_heap.py`` counts the permanent generation over many evaluations). Pure: no rclpy.
"""

import gc


def freeze_survivors() -> None:
    """
    Collect the young generations (so that garbage cycles made since the last round go now),
    then move every object left to the permanent generation.

    Both steps are cheap: the collection walks only the young objects, and the freeze splices
    lists (O(1)). (``gc.get_freeze_count()`` is not: it walks the permanent generation, 70 ms
    with 1,000 trainers, so it is left to tests.)
    """
    gc.collect(1)
    gc.freeze()
