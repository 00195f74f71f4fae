"""Wait for something a ROS graph does in another thread: the one polling loop of the
conformance kit, the ``ctrlz`` CLI and the tests. Pure (no rclpy): the caller decides what a
timeout means (a failed check, exit 3, a failed test)."""

import time
from typing import Callable, Optional, TypeVar

T = TypeVar('T')


def poll(predicate: Callable[[], T], timeout: float, interval: float = 0.05,
         give_up: Optional[Callable[[], bool]] = None) -> Optional[T]:
    """
    Call ``predicate`` every ``interval`` seconds until it returns something truthy.

    :param timeout: Seconds; ``predicate`` is called at least once, and once more at the end.
    :param give_up: Checked after each false answer: True stops at once (a process died).
    :return: The first truthy value, or None on timeout (or giving up).
    """
    deadline = time.monotonic() + timeout
    while True:
        value = predicate()
        if value:
            return value
        if time.monotonic() >= deadline or (give_up is not None and give_up()):
            return None
        time.sleep(interval)
