"""``/diagnostics`` for every watched trainer, in rounds of slices that never block the executor.

A round publishes one ``DiagnosticArray`` per :data:`DIAGNOSTICS_SLICE` trainers, each later
slice its own executor event (a one-shot-per-slice timer; the events executor has no guard
conditions), so evaluations waiting in the queue run between the slices: a round for 1,000
trainers in one message blocked the executor ~200 ms (bench_scale). Trainers whose status did
not change since the last round reuse their message.
"""

import time
from typing import Callable, Dict, List, Tuple

from ctrlz_msgs_py import names
from ctrlz_msgs_py.diagnostics import status_to_msg
from ctrlz_msgs_py.qos import DIAGNOSTICS_QOS
from ctrlz_msgs_py.records import clip, SupervisorStatus
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus

#: Trainers per /diagnostics message: a slice's work (3-8 ms of CPU for 50, 3-35 ms on the
#: loaded 2 cores of bench_scale) is what an evaluation may wait behind.
DIAGNOSTICS_SLICE = 50


class DiagnosticsRounds:
    """
    Publish ``/diagnostics`` for a node, a round at a time.

    :param node: The node that publishes (its executor runs the slices).
    :param status_of: ``(namespace, monotonic now) -> SupervisorStatus``, the status to publish.
    :param clock: The clock of the slice timer (the node's steady clock).
    """

    def __init__(self, node, status_of: Callable[[str, float], SupervisorStatus], clock):
        self._node = node
        self._status_of = status_of
        self._publisher = node.create_publisher(DiagnosticArray, names.DIAGNOSTICS_TOPIC,
                                                DIAGNOSTICS_QOS)
        #: The trainers of the round in progress, and each one's last status and its message.
        self._round: List[str] = []
        self._messages: Dict[str, Tuple[SupervisorStatus, DiagnosticStatus]] = {}
        self._slice = node.create_timer(1e-3, self._publish_slice, clock=clock,
                                        autostart=False)

    def start(self, namespaces) -> None:
        """Start a round over ``namespaces`` (ignored while the last round is still going: it
        is the current state soon enough)."""
        if self._round:
            return
        self._round = sorted(namespaces)
        self._publish_slice()

    def _publish_slice(self) -> None:
        try:
            now = time.monotonic()
            chunk = self._round[:DIAGNOSTICS_SLICE]
            del self._round[:DIAGNOSTICS_SLICE]
            msg = DiagnosticArray()
            msg.header.stamp = self._node.get_clock().now().to_msg()
            for ns in chunk:
                status = self._status_of(ns, now)
                cached = self._messages.get(ns)
                if cached is None or cached[0] != status:
                    cached = self._messages[ns] = (status, status_to_msg(status))
                msg.status.append(cached[1])
            self._publisher.publish(msg)
        except Exception as exc:
            self._round = []
            self._node.get_logger().error(f'diagnostics: {type(exc).__name__}: {clip(exc)}')
        if self._round:
            if self._slice.is_canceled():
                self._slice.reset()
        elif not self._slice.is_canceled():
            self._slice.cancel()
