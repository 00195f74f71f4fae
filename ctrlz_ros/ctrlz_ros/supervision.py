"""The supervision of one trainer, free of ROS: what the supervisor node does per namespace.

:class:`Supervision` keeps one trainer's history of checkpoints (evaluation returns and,
when the trainer sends them, the weights), persists it when a :class:`~.store.HistoryStore` is
given, runs the continual-improvement test on every evaluation and plans the revert, with
bounded retries and exponential backoff. The node (:mod:`.supervisor_node`) only moves
messages in and service calls out; everything that can be decided without ROS is here, so it
is tested without ROS.
"""

from dataclasses import dataclass
import logging
from typing import Dict, Optional

from ctrlz_msgs_py.codec import CheckpointError, decode_checkpoint
from ctrlz_msgs_py.records import (
    Evaluation, LEVEL_ERROR, LEVEL_OK, LEVEL_WARN, SupervisorStatus,
)
import numpy as np

from .decision import Decision, decide
from .history import DuplicateCheckpointError, History, HistoryError, Record
from .statistics import ReturnsError
from .store import HistoryStore


class Dropped(Exception):
    """A message that was refused; the message says why. Nothing stored was changed."""

    def __init__(self, message: str, *, replay: bool = False):
        super().__init__(message)
        #: True for an exact copy of something already held (a transient-local replay after a
        #: restart): worth a debug line, not a warning.
        self.replay = replay


@dataclass
class RevertPlan:
    """A revert the supervisor has decided and not yet had acknowledged."""

    target_id: int
    rho: float
    reason: str
    #: The checkpoint whose evaluation triggered it.
    trigger_id: int
    attempts: int = 0
    #: Monotonic time before which no new attempt is made (backoff).
    not_before: float = 0.0
    #: Monotonic time the attempt in flight was sent, or None.
    in_flight_since: Optional[float] = None
    last_error: str = ''


class Supervision:
    """
    One supervised trainer.

    :param namespace: The trainer's namespace (normalized, e.g. ``'/robot1'``).
    :param test: ``mann_whitney``, ``gaussian`` or ``mean``.
    :param threshold: Revert when the minimum rho is below it.
    :param policy: ``all`` or ``best_k``.
    :param k: The bound for ``best_k``.
    :param store: Where to persist the history, or None to keep it in memory.
    :param max_attempts: Attempts of one revert before giving up.
    :param backoff_s: The first retry delay; doubled after each failure.
    :param logger: Where problems found while loading the store go.
    """

    def __init__(self, namespace: str, *, test: str = 'mann_whitney', threshold: float = 0.1,
                 policy: str = 'all', k: Optional[int] = None,
                 store: Optional[HistoryStore] = None, max_attempts: int = 5,
                 backoff_s: float = 0.5, logger=None):
        self.namespace = namespace
        self.test = test
        self.threshold = threshold
        self.store = store
        self.max_attempts = max_attempts
        self.backoff_s = backoff_s
        self._log = logger or logging.getLogger('ctrlz_ros.supervision')
        self.history = History(policy, k)
        #: Checkpoint bytes by id, when no store holds them (the store keeps them on disk).
        self._blobs: Dict[int, bytes] = {}
        self._with_weights: set = set()
        self.evaluations = 0
        #: Re-evaluations pooled into a checkpoint's record (the winner's-curse guard).
        self.reevaluations = 0
        self.reverts = 0
        self.failed_reverts = 0
        self.dropped = 0
        self.last_decision: Optional[Decision] = None
        self.last_revert_target: Optional[int] = None
        self.last_problem = ''
        self.last_evaluation_stamp: Optional[float] = None
        self.plan: Optional[RevertPlan] = None
        if store is not None:
            self._load()

    # -- persistence ------------------------------------------------------------------------

    def _load(self):
        records, with_checkpoint, problems = self.store.load(self.namespace)
        for problem in problems:
            self._log.warning(f'{self.namespace or "/"}: store: {problem}')
        state = self.store.load_state(self.namespace)
        # The highest id ever seen, so that an id evicted before the restart stays refused.
        last_id = state.get('last_id')
        self.history = History.from_records(
            records, self.history.policy, self.history.k,
            last_id=last_id if isinstance(last_id, int) else None)
        self._with_weights = set(with_checkpoint) & set(self.history.ids())
        for name in ('evaluations', 'reevaluations', 'reverts', 'failed_reverts', 'dropped'):
            value = state.get(name, 0)
            setattr(self, name, int(value) if isinstance(value, (int, float)) else 0)
        self.last_revert_target = state.get('last_revert_target')
        if records:
            self._log.info(
                f'{self.namespace or "/"}: resumed {len(self.history)} checkpoints '
                f'(latest {self.history.last_id}, {len(self._with_weights)} with weights, '
                f'{self.reverts} reverts) from {self.store.directory}')

    def _save_state(self):
        if self.store is not None:
            self.store.save_state(self.namespace, {
                'evaluations': self.evaluations, 'reevaluations': self.reevaluations,
                'reverts': self.reverts,
                'failed_reverts': self.failed_reverts, 'dropped': self.dropped,
                'last_revert_target': self.last_revert_target,
                'last_id': self.history.last_id,
            })

    def _forget(self, checkpoint_id: int):
        self._blobs.pop(checkpoint_id, None)
        self._with_weights.discard(checkpoint_id)
        if self.store is not None:
            self.store.delete(self.namespace, checkpoint_id)

    # -- inputs -----------------------------------------------------------------------------

    def drop(self, reason: str) -> Dropped:
        """Count a refused message and return the exception to raise for it."""
        self.dropped += 1
        self.last_problem = reason
        return Dropped(reason)

    def on_evaluation(self, evaluation: Evaluation, stamp: float = 0.0,
                      env_step: Optional[int] = None) -> Decision:
        """
        Record one evaluation and run the continual-improvement test on it.

        The current evaluation is compared against every earlier checkpoint, then added to the
        history. A revert decision becomes :attr:`plan` (replacing a plan not yet in flight: a
        newer evaluation supersedes an older verdict).

        :raises Dropped: For a duplicate, out-of-order or invalid evaluation; the history is
            unchanged.
        """
        cid = evaluation.checkpoint_id
        if evaluation.reevaluation:
            raise self.drop(f'evaluation of checkpoint {cid} dropped: it is re-evaluation '
                            f'{evaluation.reevaluation} (use on_reevaluation)')
        returns = np.asarray(evaluation.returns, dtype=np.float64)
        if cid in self.history and np.array_equal(self.history.get(cid).returns, returns):
            raise Dropped(f'evaluation of checkpoint {cid} already recorded', replay=True)
        try:
            decision = decide(cid, returns, self.history, test=self.test,
                              threshold=self.threshold)
            evicted = self.history.add(cid, returns, env_step=env_step, stamp=stamp)
        except DuplicateCheckpointError as exc:
            raise self.drop(f'evaluation dropped: {exc} (with different returns)') from None
        except (HistoryError, ReturnsError) as exc:
            raise self.drop(f'evaluation dropped: {exc}') from None
        self.evaluations += 1
        self.last_evaluation_stamp = stamp
        self.last_decision = decision
        # With best_k, a checkpoint worse than all k kept ones is evicted at once.
        if self.store is not None and cid in self.history:
            self.store.save_evaluation(self.namespace, self.history.get(cid))
            if cid in self._blobs:  # weights that arrived before their evaluation
                self.store.save_checkpoint(self.namespace, cid, self._blobs.pop(cid))
        for old in evicted:
            self._forget(old)
        if self.plan is not None and self.plan.in_flight_since is None:
            self._log.info(
                f'{self.namespace or "/"}: revert to {self.plan.target_id} superseded by the '
                f'evaluation of checkpoint {cid}')
            self.plan = None
        if decision.revert and decision.target_id is not None:
            self.plan = RevertPlan(target_id=decision.target_id, rho=decision.min_rho,
                                   reason=decision.reason, trigger_id=cid)
        self._save_state()
        return decision

    def on_reevaluation(self, evaluation: Evaluation) -> Record:
        """
        Pool a re-evaluation of a held checkpoint (made by the trainer right after a revert to
        it) into that checkpoint's record. No test is run: the policy evaluated is the
        checkpoint itself. The n-th re-evaluation is pooled once; a replay of one already
        pooled is dropped quietly.

        :return: The checkpoint's record with the pooled returns.
        :raises Dropped: For a checkpoint not held, a replay, or invalid returns.
        """
        cid, n = evaluation.checkpoint_id, evaluation.reevaluation
        if cid not in self.history:
            last = self.history.last_id
            if last is not None and cid <= last:  # evicted by best_k: nothing to pool into
                raise Dropped(f're-evaluation {n} of checkpoint {cid}: no longer held',
                              replay=True)
            raise self.drop(f're-evaluation {n} of checkpoint {cid} dropped: unknown checkpoint')
        if n <= self.history.get(cid).reevaluations:
            raise Dropped(f're-evaluation {n} of checkpoint {cid} already pooled', replay=True)
        try:
            record = self.history.pool(cid, evaluation.returns)
        except ReturnsError as exc:
            raise self.drop(f're-evaluation dropped: {exc}') from None
        self.reevaluations += 1
        if self.store is not None:
            self.store.save_evaluation(self.namespace, record)
        self._save_state()
        return record

    def on_checkpoint(self, label_id: int, blob: bytes) -> int:
        """
        Record a checkpoint's weights.

        :param label_id: The id in the message label; must match the metadata.
        :param blob: The safetensors bytes; decoded and verified (sha256), never unpickled.
        :return: The checkpoint id.
        :raises Dropped: For garbage, a mismatched id, an id that is neither in the history
            nor newer than it, or a second, different blob for the same id.
        """
        try:
            meta = decode_checkpoint(blob).meta
        except CheckpointError as exc:
            raise self.drop(f'checkpoint dropped: {exc}') from None
        cid = meta.checkpoint_id
        if cid != label_id:
            raise self.drop(f'checkpoint dropped: label says {label_id}, metadata says {cid}')
        if cid in self._with_weights or cid in self._blobs:
            raise Dropped(f'checkpoint {cid} already stored', replay=True)
        last = self.history.last_id
        if cid not in self.history and last is not None and cid <= last:
            raise self.drop(
                f'checkpoint {cid} dropped: it is not in the history (evicted, or older than '
                f'the latest evaluation {last} without one of its own)')
        if cid in self.history and self.store is not None:
            self.store.save_checkpoint(self.namespace, cid, blob)
        else:
            # No store, or weights ahead of their evaluation: hold the bytes in memory.
            self._blobs[cid] = bytes(blob)
            self._trim_early_blobs()
        self._with_weights.add(cid)
        return cid

    def _trim_early_blobs(self, keep: int = 8):
        # Weights whose evaluation never comes must not pile up.
        early = sorted(c for c in self._blobs if c not in self.history)
        for cid in early[:-keep] if len(early) > keep else []:
            self._blobs.pop(cid)
            self._with_weights.discard(cid)

    def has_weights(self, checkpoint_id: int) -> bool:
        """:return: Whether the supervisor holds this checkpoint's weights."""
        return checkpoint_id in self._with_weights

    def checkpoint_bytes(self, checkpoint_id: int) -> Optional[bytes]:
        """:return: The stored weights of a checkpoint, or None."""
        if checkpoint_id in self._blobs:
            return self._blobs[checkpoint_id]
        if self.store is not None and self.store.has_checkpoint(self.namespace, checkpoint_id):
            return self.store.checkpoint_path(self.namespace, checkpoint_id).read_bytes()
        return None

    # -- the revert -------------------------------------------------------------------------

    def due_revert(self, now: float) -> Optional[RevertPlan]:
        """:return: The plan if an attempt should be sent now, else None."""
        plan = self.plan
        if plan is None or plan.in_flight_since is not None or now < plan.not_before:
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
        plan.last_error = error
        self.last_problem = f'revert to {plan.target_id}: {error}'
        if plan.attempts >= self.max_attempts:
            self.failed_reverts += 1
            self.plan = None
            self._save_state()
            return False
        plan.not_before = now + self.backoff_s * 2 ** (plan.attempts - 1)
        return True

    def revert_succeeded(self):
        """Record that the trainer accepted the planned revert."""
        self.reverts += 1
        self.last_revert_target = self.plan.target_id
        self.plan = None
        self._save_state()

    # -- diagnostics ------------------------------------------------------------------------

    def status(self, now: Optional[float] = None, stale_after_s: float = 0.0) -> SupervisorStatus:
        """:return: This trainer's diagnostics."""
        best = self.history.best()
        decision = self.last_decision
        level, message = LEVEL_OK, 'waiting for the first evaluation'
        if decision is not None:
            message = f'checkpoint {decision.checkpoint_id}: {decision.reason}'
        if self.plan is not None:
            level = LEVEL_WARN
            message = (f'reverting to checkpoint {self.plan.target_id} '
                       f'(attempt {self.plan.attempts}/{self.max_attempts}'
                       + (f', last error: {self.plan.last_error}' if self.plan.last_error else '')
                       + ')')
        elif self.failed_reverts and self.last_problem.startswith('revert'):
            level, message = LEVEL_ERROR, f'gave up: {self.last_problem}'
        if (stale_after_s > 0 and now is not None and self.last_evaluation_stamp is not None
                and now - self.last_evaluation_stamp > stale_after_s and level == LEVEL_OK):
            level = LEVEL_WARN
            message = (f'no evaluation for {now - self.last_evaluation_stamp:.0f} s '
                       f'(trainer stopped?); ' + message)
        extra = (('weights', str(len(self._with_weights))),
                 ('reevaluations', str(self.reevaluations)),
                 ('last_problem', self.last_problem))
        return SupervisorStatus(
            namespace=self.namespace, level=level, message=message,
            checkpoints=len(self.history), evaluations=self.evaluations, reverts=self.reverts,
            failed_reverts=self.failed_reverts,
            best_checkpoint=None if best is None else best.checkpoint_id,
            last_checkpoint=self.history.last_id,
            last_min_rho=None if decision is None else decision.min_rho,
            last_revert_target=self.last_revert_target, dropped_messages=self.dropped,
            test=self.test, threshold=self.threshold, extra=extra)

