"""A listener of ``/diagnostics``: the latest ctrlz status of every trainer a supervisor reports.

One listener for the operator's CLI (``ctrlz status``, ``ctrlz watch``), the conformance kit
(:mod:`.testing`), the tests and the benchmarks.
"""

import threading
import time
from typing import Callable, Optional

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus

from . import names
from .diagnostics import status_from_msg
from .qos import DIAGNOSTICS_QOS
from .records import ContractError, SupervisorStatus


class DiagnosticsListener:
    """
    The latest ctrlz status of every trainer a supervisor reports on ``/diagnostics``.

    :param node: An rclpy node that something spins (e.g. a :class:`~.testing.SpunContext`'s).
    :param on_status: Called with ``(status, entry)`` for every ctrlz status received (in the
        executor's thread), ``entry`` being its ``DiagnosticStatus``.
    """

    def __init__(self, node,
                 on_status: Optional[Callable[[SupervisorStatus, DiagnosticStatus], None]] = None):
        #: namespace -> :class:`~ctrlz_msgs_py.records.SupervisorStatus`
        self.latest = {}
        #: monotonic time of the first ctrlz status received, or None
        self.first_at: Optional[float] = None
        self._lock = threading.Lock()
        self._node = node
        self._on_status = on_status
        self._subscription = node.create_subscription(DiagnosticArray, names.DIAGNOSTICS_TOPIC,
                                                      self._on_msg, DIAGNOSTICS_QOS)

    def _on_msg(self, msg):
        for entry in msg.status:
            try:
                status = status_from_msg(entry)
            except ContractError:
                continue  # another publisher's diagnostics
            with self._lock:
                self.latest[status.namespace] = status
                self.first_at = self.first_at or time.monotonic()
            if self._on_status is not None:
                self._on_status(status, entry)

    def get(self, namespace: str):
        """:return: The trainer's latest status, or None."""
        with self._lock:
            return self.latest.get(namespace)

    def snapshot(self) -> dict:
        """:return: A copy of the latest status of every trainer."""
        with self._lock:
            return dict(self.latest)

    def close(self) -> None:
        """Stop listening (the statuses held stay)."""
        if self._subscription is not None:
            self._node.destroy_subscription(self._subscription)
            self._subscription = None
