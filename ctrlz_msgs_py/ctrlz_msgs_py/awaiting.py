"""The trainer waits, bounded, for the supervisor's decision on each evaluation it publishes.

The paper's Algorithm 1 tests and reverts inside the training loop, before the next step:

    11  Evaluate pi by repeating steps 6-7 for M episodes ...
    12  Calculate rho ... for current policy compared against each previous policy
    13  if min(rho) < rho_threshold then
    14      Revert to previous policy corresponding to min(rho)

Over DDS the supervisor answers asynchronously, so a trainer that goes straight on applies a
revert at whichever episode boundary follows its arrival: a few milliseconds of scheduling
move it by an episode, and two runs of one seed part from there. A trainer that waits for the
decision on the evaluation it just published (and, when the decision is a revert, for the
revert request itself) applies every revert at the boundary right after the evaluation, as the
paper does, whatever the timing; with everything else seeded, a supervised run is then the same
run each time on one machine.

The wait is bounded and never stalls training for long: it is skipped while no decision
publisher is matched (no supervisor), it ends at ``timeout_s``, and after
:data:`MAX_MISSES` waits in a row that timed out it is skipped until a decision arrives again
(a supervisor that drops this trainer's evaluations, e.g. for a bad hmac, costs at most that).
Decisions arrive from the network: a message that does not parse is dropped and counted, and
only the awaited run and checkpoint end a wait.
"""

from collections import OrderedDict
import threading
import time
from typing import Callable, Optional

from . import names
from .diagnostics import decision_from_msg
from .records import ContractError, DecisionRecord

#: Waits in a row that may time out before the trainer stops waiting (until a decision comes).
MAX_MISSES = 3
#: Decisions kept for a wait that begins after its decision arrived (ids of this run).
KEPT_DECISIONS = 16

#: The outcomes of :meth:`DecisionWaiter.wait`.
KEPT, REVERT, TIMEOUT, SKIPPED = 'kept', 'revert', 'timeout', 'skipped'


class DecisionWaiter:
    """
    Subscribe to ``<ns>/ctrlz/decision`` and wait for the decision on one checkpoint.

    :param node: The trainer's node (its executor delivers the decisions).
    :param namespace: The trainer's namespace.
    :param revert_scheduled: Whether a revert is now scheduled in the trainer (the wait for a
        revert decision ends when it is).
    :param signed: Whether the trainer signs its evaluations (names the likely cause when a
        matched supervisor sends no decision).
    """

    def __init__(self, node, namespace: str, revert_scheduled: Callable[[], bool], *,
                 signed: bool = False):
        from diagnostic_msgs.msg import DiagnosticStatus

        from .qos import DECISION_QOS

        self._revert_scheduled = revert_scheduled
        self._signed = signed
        self._decided_any = False
        self._log = node.get_logger()
        self._changed = threading.Condition()
        self._decisions: 'OrderedDict[tuple, DecisionRecord]' = OrderedDict()
        self._misses = 0
        #: Counts, for diagnostics and tests.
        self.waits = self.timeouts = self.skipped = self.malformed = 0
        self._subscription = node.create_subscription(
            DiagnosticStatus, names.decision_topic(namespace), self._on_decision, DECISION_QOS)

    @property
    def supervised(self) -> bool:
        """Whether a decision publisher (a supervisor) is matched."""
        return self._subscription.get_publisher_count() > 0

    def notify(self) -> None:
        """Wake a wait (call it when a revert was scheduled)."""
        with self._changed:
            self._changed.notify_all()

    def _on_decision(self, msg) -> None:
        try:
            record = decision_from_msg(msg)
        except ContractError as exc:
            self.malformed += 1
            self._log.warning(f'decision dropped: {exc}', throttle_duration_sec=5.0)
            return
        with self._changed:
            self._decisions[(record.run_id, record.checkpoint)] = record
            while len(self._decisions) > KEPT_DECISIONS:
                self._decisions.popitem(last=False)
            self._misses = 0
            self._decided_any = True
            self._changed.notify_all()

    def wait(self, run_id: str, checkpoint_id: int, timeout_s: float,
             stop: Optional[threading.Event] = None) -> str:
        """
        Block until the decision on ``checkpoint_id`` of ``run_id`` has arrived and, if it is a
        revert, until a revert is scheduled; at most ``timeout_s``. Call it from the learning
        loop's thread right after publishing the evaluation, never from a callback.

        :return: :data:`KEPT` or :data:`REVERT` (decided), :data:`TIMEOUT`, or :data:`SKIPPED`
            (no supervisor matched, waits switched off by misses, or ``stop`` set).
        """
        if timeout_s <= 0 or not self.supervised or (stop is not None and stop.is_set()):
            self.skipped += 1
            return SKIPPED
        deadline = time.monotonic() + timeout_s
        with self._changed:
            if self._misses >= MAX_MISSES:
                self.skipped += 1
                return SKIPPED
            self.waits += 1
            while True:
                record = self._decisions.get((run_id, checkpoint_id))
                if record is not None and (not record.revert or self._revert_scheduled()):
                    return REVERT if record.revert else KEPT
                if stop is not None and stop.is_set():
                    self.skipped += 1
                    return SKIPPED
                left = deadline - time.monotonic()
                if left <= 0:
                    break
                # Short slices: a stop, or a revert scheduled without a notify, is seen soon.
                self._changed.wait(min(left, 0.05))
            self.timeouts += 1
            self._misses += 1
            misses = self._misses
        waited = 'decision' if record is None else f'revert to checkpoint {record.target}'
        cause = '' if record is not None or self._decided_any else self._likely_cause()
        if misses >= MAX_MISSES:
            self._log.warning(
                f'no {waited} for checkpoint {checkpoint_id} within {timeout_s:g} s, '
                f'{misses} times in a row: training goes on without waiting for decisions '
                f'until one arrives{cause}')
        else:
            self._log.warning(f'no {waited} for checkpoint {checkpoint_id} within '
                              f'{timeout_s:g} s: training goes on{cause}',
                              throttle_duration_sec=5.0)
        return TIMEOUT

    def _likely_cause(self) -> str:
        # A supervisor is matched and has decided nothing for this trainer yet: most often it
        # drops every evaluation on its signature, which only its own log says.
        if self._signed:
            return ('; a supervisor is matched but has decided nothing yet: likely cause, '
                    'signature refused (its auth_key_file holds another key than this '
                    "trainer's; its log says 'unauthenticated evaluation dropped')")
        return ('; a supervisor is matched but has decided nothing yet: likely cause, '
                'signature refused (it has an auth_key_file and this trainer signs nothing: '
                "give both the same key; its log says 'unauthenticated evaluation dropped')")
