"""Reverts and diagnostics of one supervised run (a part of :class:`~.supervision.Supervision`).

:class:`RevertPlan` is a decided revert; :class:`Reverting` holds what the supervision does with
it (attempts, backoff, giving up, success) and the diagnostics that show it. Pure: no rclpy.
"""

from dataclasses import dataclass
import math
import re
from typing import Dict, Optional

from ctrlz_msgs_py.records import clip, LEVEL_ERROR, LEVEL_OK, LEVEL_WARN, SupervisorStatus

_SHA256 = re.compile(r'[0-9a-f]{64}')


@dataclass
class RevertPlan:
    """A revert the supervisor has decided and not yet had acknowledged."""

    target_id: int
    rho: float
    reason: str
    #: The checkpoint whose evaluation triggered it (sent as ``trigger_id``: the trainer
    #: treats a repeat of an accepted (target, trigger) as done).
    trigger_id: int
    attempts: int = 0
    #: Monotonic time before which no new attempt is made (backoff).
    not_before: float = 0.0
    #: Monotonic time the attempt in flight was sent, or None.
    in_flight_since: Optional[float] = None
    last_error: str = ''
    #: The writer ticket of the journal line that holds this plan: no attempt before it is
    #: durable, so a supervisor killed after deciding resumes the plan.
    ticket: int = 0
    #: Loaded from the journal after a restart: possibly applied already (see
    #: :meth:`~.supervision.Supervision.on_evaluation`).
    resumed: bool = False
    #: The target's content sha256 ('' when its weights were never received): sent with
    #: every attempt, so a trainer that no longer holds the target fetches and verifies it.
    sha256: str = ''

    def to_state(self) -> dict:
        return {'target_id': self.target_id, 'rho': self.rho, 'reason': self.reason,
                'trigger_id': self.trigger_id, 'attempts': self.attempts,
                'sha256': self.sha256}

    @classmethod
    def from_state(cls, state) -> Optional['RevertPlan']:
        try:
            plan = cls(int(state['target_id']), float(state['rho']), str(state['reason']),
                       int(state['trigger_id']), int(state.get('attempts', 0)))
        except (TypeError, KeyError, ValueError):
            return None
        sha256 = state.get('sha256', '')
        plan.sha256 = sha256 if isinstance(sha256, str) and _SHA256.fullmatch(sha256) else ''
        return plan if plan.target_id >= 0 and math.isfinite(plan.rho) else None


def reverts_to_from_state(value, history) -> Dict[int, int]:
    """:return: The journaled revert counts by checkpoint, what of them is valid and held."""
    if not isinstance(value, dict):
        return {}
    counts = {}
    for key, count in value.items():
        try:
            cid = int(key)
        except (TypeError, ValueError):
            continue
        if cid in history and isinstance(count, int) and not isinstance(count, bool) \
                and count > 0:
            counts[cid] = count
    return counts


class Reverting:
    """The revert and diagnostics methods of :class:`~.supervision.Supervision`."""

    # -- the revert -------------------------------------------------------------------------

    def retired(self) -> frozenset:
        """:return: The checkpoints the revert cap leaves out of the test (none without a cap)."""
        cap = self.config.max_reverts_per_checkpoint
        if not cap:
            return frozenset()
        return frozenset(c for c, n in self.reverts_to.items() if n >= cap)

    def due_revert(self, now: float, durable: Optional[int] = None) -> Optional[RevertPlan]:
        """
        :param durable: The writer's durable ticket: a plan is sent only once persisted.
        :return: The plan if an attempt should be sent now, else None.
        """
        plan = self.plan
        if plan is None or plan.in_flight_since is not None or now < plan.not_before:
            return None
        if self.store is not None and plan.ticket > (self.writer.durable if durable is None
                                                     else durable):
            return None
        return plan

    def revert_sent(self, now: float):
        """Mark the planned revert as in flight."""
        self.plan.attempts += 1
        self.plan.in_flight_since = now

    def revert_failed(self, now: float, error: str) -> bool:
        """
        Record a failed attempt (no service, refused, timed out).

        :return: True if it will be retried, False if the plan was given up.
        """
        plan = self.plan
        if plan is None:
            return False
        if plan.in_flight_since is None:  # failed before sending (e.g. no service)
            plan.attempts += 1
        plan.in_flight_since = None
        plan.last_error = clip(error)
        self.last_problem = f'revert to {plan.target_id}: {plan.last_error}'
        if plan.attempts >= self.config.revert_attempts:
            self.failed_reverts += 1
            self.gave_up = True
            self.plan = None
            self._save_state()
            return False
        plan.not_before = now + self.config.revert_backoff_s * 2 ** (plan.attempts - 1)
        return True

    def revert_succeeded(self):
        """Record that the trainer accepted the planned revert (clears a given-up ERROR)."""
        self.revert_accepted(self.plan)

    def revert_accepted(self, plan: RevertPlan):
        """
        Record that the trainer accepted ``plan``: the current plan (which is then done), or
        one a newer evaluation replaced while its call was in flight. The trainer applies
        every revert it accepts, so each one counts, superseded or not.
        """
        self.reverts += 1
        self.reverts_to[plan.target_id] = self.reverts_to.get(plan.target_id, 0) + 1
        self.last_revert_target = plan.target_id
        if self.plan is plan:
            self.plan = None
            self.gave_up = False
        self._save_state()

    def finish(self, message: str, last_checkpoint: int = -1) -> None:
        """Record the trainer's word that this run is over (``<ns>/ctrlz/finished``): from
        then on it is shown as finished (OK), not as stale or gone."""
        self.finished = f'finished: {message}' + (
            f' (last checkpoint {last_checkpoint})' if last_checkpoint >= 0 else '')
        if self.plan is not None:  # a finished trainer restores nothing more: not retried
            self.last_problem = (f'revert to {self.plan.target_id} not applied: the run '
                                 'finished first')
            self.plan = None
            self._save_state()

    # -- diagnostics ------------------------------------------------------------------------

    def auto_stale_after_s(self, floor: float = 30.0, first: float = 600.0) -> float:
        """
        :return: The stale time derived from the evaluation period: 3 times the median interval
            of the last evaluations (at least ``floor``), or ``first`` before two evaluations.
        """
        stamps = list(self._stamps)
        if len(stamps) < 2:
            return first
        intervals = sorted(b - a for a, b in zip(stamps, stamps[1:]))
        return max(floor, 3.0 * intervals[len(intervals) // 2])

    def status(self, now: Optional[float] = None, stale_after_s: float = 0.0, *,
               watched_since: Optional[float] = None,
               publisher_gone: bool = False, extra=()) -> SupervisorStatus:
        """
        :param stale_after_s: Warn after this long without an evaluation; 0: never; < 0: the
            automatic time (:meth:`auto_stale_after_s`).
        :param watched_since: When the trainer was first seen, for one that never evaluates.
        :param publisher_gone: The trainer's evaluation publisher has left the graph.
        :param extra: More ``(key, value)`` pairs for the status (the node's own).
        :return: This trainer's diagnostics.
        """
        best = self.history.best()
        decision = self.last_decision
        level, message = LEVEL_OK, 'waiting for the first evaluation'
        if decision is not None:
            message = f'checkpoint {decision.checkpoint_id}: {decision.reason}'
        if self.plan is not None:
            level = LEVEL_WARN
            message = (f'reverting to checkpoint {self.plan.target_id} '
                       f'(attempt {self.plan.attempts}/{self.config.revert_attempts}'
                       + (f', last error: {self.plan.last_error}' if self.plan.last_error else '')
                       + ')')
        elif self.gave_up:
            level, message = LEVEL_ERROR, f'gave up: {self.last_problem}'
        if stale_after_s < 0:
            stale_after_s = self.auto_stale_after_s()
        since = self.last_evaluation_stamp if self.last_evaluation_stamp is not None \
            else watched_since
        if level == LEVEL_OK and self.finished is not None:
            message = f'{self.finished}; {message}'  # gone or quiet: as it said it would be
        elif level == LEVEL_OK and publisher_gone:
            level, message = LEVEL_WARN, 'the trainer left the graph (stopped?); ' + message
        elif (level == LEVEL_OK and stale_after_s > 0 and now is not None and since is not None
              and now - since > stale_after_s):
            level = LEVEL_WARN
            message = (f'no evaluation for {now - since:.0f} s (trainer stopped?); ' + message)
        extra = (('weights', str(len(self._weights))),
                 ('weights_bytes', str(self.weights_bytes)),
                 ('max_weights_bytes', str(self.config.max_weights_bytes)),
                 ('weights_evicted', str(self.weights_evicted)),
                 ('reevaluations', str(self.reevaluations)),
                 ('retired_checkpoints', str(len(self.retired()))),
                 ('missed_evaluations', str(self.missed_evaluations)),
                 ('history_bounded_out', str(self.history.bounded_out)),
                 ('manual_reverts', str(self.manual_reverts)),
                 ('run_id', self.run_id),
                 ('last_problem', self.last_problem)) + tuple(extra)
        return SupervisorStatus(
            namespace=self.namespace, level=level, message=message,
            checkpoints=len(self.history), evaluations=self.evaluations,
            reverts=self.reverts + self.manual_reverts,
            failed_reverts=self.failed_reverts,
            best_checkpoint=None if best is None else best.checkpoint_id,
            last_checkpoint=self.history.last_id,
            last_min_rho=None if decision is None else decision.min_rho,
            last_revert_target=self.last_revert_target, dropped_messages=self.dropped,
            test=self.config.test, threshold=self.config.threshold, extra=extra)
