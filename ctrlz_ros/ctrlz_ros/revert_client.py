"""The supervisor's calls to each trainer's ``<ns>/ctrlz/revert`` service.

A decided revert (a :class:`~.core.reverting.RevertPlan` of the trainer's current run) is sent the
moment it is decided, from the evaluation's callback. With a store, the plan must be durable
first: the callback waits for the writer thread's fsync of the plan's journal line, which the
writer does at once for such a line (about a millisecond; bounded by ``durable_wait_s``, after
which a timer tries again). Nothing polls: a timeout and each retry's backoff are one-shot
timers of that trainer. The decisions (attempts, backoff, giving up) are the ROS-free
:class:`~.core.reverting.Reverting`'s; this module only moves them onto ROS.
"""

import time
from typing import Callable, Dict, Set

from ctrlz_msgs_py import names
from ctrlz_msgs_py.convert import revert_request_to_srv, revert_result_from_srv
from ctrlz_msgs_py.records import clip, RevertRequest
from rcl_interfaces.srv import SetParametersAtomically

__all__ = ['RevertClient']

#: Seconds between two of :meth:`RevertClient.prepare`'s checks of an absent service.
PREPARE_PERIOD_S = 1.0


class RevertClient:
    """
    :param node: The supervisor node (clients, timers and the guard condition are its).
    :param current: ``current(ns)`` returns the :class:`~.core.supervision.Supervision` of the
        trainer's current run.
    :param timeout_s: ``timeout_s()`` returns the seconds an attempt may take (a parameter).
    :param key: The HMAC key requests are signed with, or None.
    :param durable_wait_s: How long the callback waits for a plan's journal line.
    :param clock: The timers' clock (steady time, whatever ``use_sim_time`` says).
    """

    def __init__(self, node, current: Callable, timeout_s: Callable[[], float], key=None,
                 durable_wait_s: float = 0.25, clock=None):
        self._node = node
        self._current = current
        self._timeout_s = timeout_s
        self._key = key
        self._durable_wait_s = durable_wait_s
        self._clock = clock
        self._clients: Dict[str, object] = {}
        self._in_flight: Dict[str, object] = {}
        #: The one pending timer (backoff, durability or timeout) of each namespace.
        self._timers: Dict[str, object] = {}
        #: Namespaces whose service was found ready (by :meth:`prepare` or an attempt), and no
        #: attempt failed since: their next attempt goes without asking again. The check is a
        #: graph query that walks every endpoint (2 ms with 300 trainers, more with more); a
        #: service gone since costs one timeout, and every retry checks again.
        self._ready: Set[str] = set()
        #: When :meth:`prepare` may next ask about a service it found absent: once a second,
        #: not once per evaluation (a trainer without the service, or a flood of evaluations
        #: for a namespace nobody serves, would pay the graph query on each).
        self._next_check: Dict[str, float] = {}

    def watch(self, ns: str) -> None:
        """Create the trainer's client, and send a plan resumed from the store."""
        self._clients[ns] = self._node.create_client(SetParametersAtomically,
                                                     names.revert_service(ns))
        self.dispatch(ns)

    def prepare(self, ns: str) -> None:
        """
        Check the trainer's service off the revert path (after an evaluation that did not
        revert), so that its first revert need not: once found ready, it is not asked again
        until an attempt fails.
        """
        try:
            if ns in self._ready:
                return
            now = time.monotonic()
            if now < self._next_check.get(ns, 0.0):
                return
            if self._clients[ns].service_is_ready():
                self._ready.add(ns)
            else:
                self._next_check[ns] = now + PREPARE_PERIOD_S
        except Exception as exc:  # a callback must never take the node down
            self._node.get_logger().error(
                f'{ns or "/"}: revert service check: {type(exc).__name__}: {clip(exc)}')

    # -- sending ----------------------------------------------------------------------------

    def dispatch(self, ns: str) -> None:
        """Send the trainer's planned revert now if it may go; else arrange to when it may."""
        try:
            self._dispatch(ns)
        except Exception as exc:  # a callback must never take the node down
            self._node.get_logger().error(
                f'{ns or "/"}: revert dispatch: {type(exc).__name__}: {clip(exc)}')

    def _dispatch(self, ns: str) -> None:
        supervision = self._current(ns)
        plan = supervision.plan
        if plan is None or plan.in_flight_since is not None:
            return
        now = time.monotonic()
        if now < plan.not_before:
            self._arm(ns, plan.not_before - now, lambda: self.dispatch(ns))
            return
        if supervision.due_revert(now) is None:  # its journal line is not durable yet
            if not supervision.writer.wait_durable(plan.ticket, self._durable_wait_s):
                self._arm(ns, 0.05, lambda: self.dispatch(ns))
                return
            now = time.monotonic()
        client = self._clients[ns]
        if ns not in self._ready:
            if not client.service_is_ready():
                self._failed(ns, supervision,
                             f'service {names.revert_service(ns)} is not available')
                return
            self._ready.add(ns)
        # The target's sha256 (a trainer that no longer holds it fetches it by that) and the
        # run: a request replayed to a restarted trainer, a new run, is refused there.
        if not plan.sha256:
            plan.sha256 = supervision.checkpoint_sha256(plan.target_id)
        request = revert_request_to_srv(RevertRequest(
            checkpoint_id=plan.target_id, reason=plan.reason, rho=float(plan.rho),
            sha256=plan.sha256, trigger_id=plan.trigger_id, run_id=supervision.run_id),
            key=self._key, namespace=ns)
        supervision.revert_sent(now)
        future = client.call_async(request)
        self._in_flight[ns] = future
        future.add_done_callback(
            lambda f, s=supervision, p=plan: self._on_response(ns, s, p, f))
        timeout = self._timeout_s()
        self._arm(ns, timeout, lambda s=supervision, p=plan: self._timed_out(ns, s, p, timeout))
        self._node.get_logger().info(
            f'{ns or "/"}: calling {names.revert_service(ns)} with checkpoint_id='
            f'{plan.target_id} (attempt {plan.attempts})')

    # -- outcomes ---------------------------------------------------------------------------

    def _on_response(self, ns: str, supervision, plan, future) -> None:
        try:
            if self._in_flight.get(ns) is future:
                del self._in_flight[ns]
            if supervision.plan is not plan:
                # Replaced by a newer decision while in flight: if the trainer applied it, it
                # counts (its own count has it); nothing else is done with it.
                if not future.cancelled() and future.exception() is None \
                        and revert_result_from_srv(future.result()).successful:
                    supervision.revert_accepted(plan)
                return
            if plan.in_flight_since is None:
                return  # timed out already
            self._disarm(ns)
            if future.cancelled() or future.exception() is not None:
                self._failed(ns, supervision, f'call failed: {future.exception()}')
                return
            result = revert_result_from_srv(future.result())
            if result.successful:
                supervision.revert_succeeded()
                # Info: the decision's line was the warning. An enabled rclpy log call costs
                # ~1 ms (it looks its caller up on disk), on the executor every revert waits on.
                self._node.get_logger().info(
                    f'{ns or "/"}: trainer accepted the revert to checkpoint {plan.target_id}'
                    + (f': {clip(result.reason)}' if result.reason else ''))
            else:
                self._failed(ns, supervision, f'trainer refused: {clip(result.reason)}')
        except Exception as exc:  # an odd response must not stop the node
            self._node.get_logger().error(
                f'{ns or "/"}: revert response: {type(exc).__name__}: {clip(exc)}')

    def _timed_out(self, ns: str, supervision, plan, timeout: float) -> None:
        if supervision.plan is not plan or plan.in_flight_since is None:
            return
        future = self._in_flight.pop(ns, None)
        if future is not None:
            self._clients[ns].remove_pending_request(future)
        self._failed(ns, supervision, f'no response within {timeout:g} s')

    def _failed(self, ns: str, supervision, error: str) -> None:
        self._ready.discard(ns)
        target = supervision.plan.target_id
        log = self._node.get_logger()
        if supervision.revert_failed(time.monotonic(), error):
            delay = supervision.plan.not_before - time.monotonic()
            log.warning(f'{ns or "/"}: revert to checkpoint {target} failed ({clip(error)}); '
                        f'retrying in {delay:.1f} s')
            self._arm(ns, delay, lambda: self.dispatch(ns))
        else:
            log.error(f'{ns or "/"}: revert to checkpoint {target} failed ({clip(error)}); '
                      f'giving up after {supervision.config.revert_attempts} attempts')

    # -- one-shot timers --------------------------------------------------------------------

    def _arm(self, ns: str, delay: float, action: Callable[[], None]) -> None:
        """Run ``action`` once after ``delay`` seconds, replacing the trainer's pending timer."""
        self._disarm(ns)
        timer = None

        def fire():
            if self._timers.get(ns) is timer:
                self._disarm(ns)
            try:
                action()
            except Exception as exc:  # a timer must never take the node down
                self._node.get_logger().error(
                    f'{ns or "/"}: revert timer: {type(exc).__name__}: {clip(exc)}')

        timer = self._node.create_timer(max(delay, 1e-4), fire, clock=self._clock)
        self._timers[ns] = timer

    def _disarm(self, ns: str) -> None:
        timer = self._timers.pop(ns, None)
        if timer is not None:
            timer.cancel()
            self._node.destroy_timer(timer)
