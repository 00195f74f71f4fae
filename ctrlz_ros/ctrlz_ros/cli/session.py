"""One rclpy context and node for a CLI command, spun in a background thread."""

from contextlib import contextmanager
import os
import signal
import threading

from ctrlz_msgs_py import names
from ctrlz_msgs_py.polling import poll
import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.signals import SignalHandlerOptions

from . import CliError, NO_ANSWER


def where() -> str:
    """:return: The ROS domain and discovery range, for "nothing answered" messages."""
    domain = os.environ.get('ROS_DOMAIN_ID', '0 (unset)')
    scope = os.environ.get('ROS_AUTOMATIC_DISCOVERY_RANGE', 'unset')
    return f'ROS_DOMAIN_ID={domain}, ROS_AUTOMATIC_DISCOVERY_RANGE={scope}'


class Session:
    """A node of the CLI's own; use as a context manager."""

    def __init__(self, name: str):
        self.context = rclpy.Context()
        # No rclpy signal handler: Ctrl-C is a plain KeyboardInterrupt in the main thread, and
        # the command closes what it holds (an MCAP file) before the context goes down.
        rclpy.init(context=self.context, signal_handler_options=SignalHandlerOptions.NO)
        self.node = rclpy.create_node(name, context=self.context,
                                      start_parameter_services=False)
        self._executor = SingleThreadedExecutor(context=self.context)
        self._executor.add_node(self.node)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._spin, name='ctrlz-cli-spin', daemon=True)
        self._thread.start()

    def _spin(self):
        while not self._stop.is_set() and self.context.ok():
            self._executor.spin_once(timeout_sec=0.05)

    def close(self):
        self._stop.set()
        self._thread.join(5)
        self._executor.remove_node(self.node)
        self.node.destroy_node()
        self._executor.shutdown()
        rclpy.try_shutdown(context=self.context)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
        return False

    def namespaces(self):
        """:return: The trainer namespaces with an evaluation topic on the graph now."""
        found = set()
        for topic, _ in self.node.get_topic_names_and_types():
            ns = names.namespace_of_evaluation_topic(topic)
            if ns is not None:
                found.add(ns)
        return sorted(found)


@contextmanager
def ctrl_c_sets():
    """
    While inside, Ctrl-C (SIGINT) sets the yielded event instead of raising KeyboardInterrupt
    wherever the main thread happens to be. A command's loop refreshes its subscriptions
    (rclpy calls that hold entity handles); a KeyboardInterrupt raised inside one can leave a
    handle held, and the context then does not shut down (once, under load, a test saw
    ``ctrlz watch`` ignore SIGINT for 15 s; not reproduced since). The loop checks the event
    and sleeps on it.
    """
    stop = threading.Event()
    previous = signal.signal(signal.SIGINT, lambda signum, frame: stop.set())
    try:
        yield stop
    finally:
        signal.signal(signal.SIGINT, previous)


def wait(predicate, timeout: float, nothing: str, interval: float = 0.05):
    """Poll until ``predicate()`` is truthy; raise :class:`CliError` (exit 3) after ``timeout``."""
    value = poll(predicate, timeout, interval)
    if not value:
        raise CliError(f'{nothing} within {timeout:g} s ({where()})', NO_ANSWER)
    return value
