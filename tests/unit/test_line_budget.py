"""The per-evaluation log line budget: at most n lines per second per key, the rest counted."""

from ctrlz_ros.core.line_budget import LineBudget


def test_lines_over_the_budget_are_counted_and_reported_by_the_next_line():
    budget = LineBudget(per_s=3)
    assert [budget.take('/a', 0.1 * i) for i in range(5)] == [0, 0, 0, -1, -1]
    # Another trainer has a budget of its own.
    assert budget.take('/b', 0.5) == 0
    # A new window: the first line says how many were left out since the last one written.
    assert budget.take('/a', 1.0) == 2
    assert budget.take('/a', 1.1) == 0


def test_a_slow_trainer_gets_every_line():
    budget = LineBudget(per_s=1)
    assert all(budget.take('/slow', 2.0 * i) == 0 for i in range(100))


def test_lines_left_out_at_the_end_of_a_burst_are_reported_once_the_window_is_over():
    budget = LineBudget(per_s=2)
    for i in range(5):
        budget.take('/a', 0.01 * i)
    assert budget.left_out('/a', 0.5) == 0  # the window is still open
    assert budget.left_out('/a', 1.2) == 3
    assert budget.left_out('/a', 2.5) == 0  # reported once
    assert budget.left_out('/unknown', 9.0) == 0
