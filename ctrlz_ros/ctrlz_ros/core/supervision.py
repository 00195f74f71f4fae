"""The supervision of one trainer, free of ROS: what the supervisor node does per namespace.

:class:`Supervision` keeps one trainer's history of checkpoints (evaluation returns and,
when the trainer sends them, the weights: :mod:`.weights`), persists it when a
:class:`~.store.HistoryStore` is given, runs the continual-improvement test on every evaluation
and plans the revert, with bounded retries and exponential backoff (:mod:`.reverting`). The
node (:mod:`.supervisor_node`) only moves messages in and service calls out; everything that
can be decided without ROS is here, so it is tested without ROS.
"""

import collections
import logging
import time
from typing import Callable, Dict, Optional

from ctrlz_msgs_py.records import (
    clip, Evaluation,
)
import numpy as np

from .decision import Decision, decide
from .documents import encode_document, encode_record
from .config import SupervisorConfig
from .history import History
from .journal import encode_line, JOURNAL, load_journal, Writer
from .checkpoint_record import Dropped, DuplicateCheckpointError, HistoryError, Record
from .reverting import reverts_to_from_state, Reverting, RevertPlan
from .statistics import ReturnsError, validate_returns
from .store import HistoryStore
from .weights import HoldingWeights


__all__ = ['Dropped', 'RevertPlan', 'Supervision']


def _history(config: SupervisorConfig) -> History:
    """:return: An empty history with the retention ``config`` names."""
    if config.history == 'best_k':
        return History('best_k', config.k)
    return History('all', max_records=config.max_history or None)


#: After this many evaluations in a row below an id that jumped ahead (and above the one
#: before the jump, each above the last), the jump is taken back: a forged id far ahead blocks
#: the genuine stream for at most ``RETRACT_AFTER - 1`` evaluations.
RETRACT_AFTER = 3

#: Counters kept in every journal line (see :mod:`.journal`).
_COUNTERS = ('evaluations', 'reevaluations', 'reverts', 'failed_reverts', 'dropped',
             'missed_evaluations', 'weights_evicted', 'manual_reverts')


class Supervision(HoldingWeights, Reverting):
    """
    One supervised trainer run.

    :param namespace: The trainer's namespace (normalized, e.g. ``'/robot1'``).
    :param config: The supervisor's settings (:class:`~.config.SupervisorConfig`; its defaults
        when None): the test, threshold and ties; the history's retention (``history``, ``k``,
        ``max_history``); the revert's attempts and backoff (``revert_attempts``,
        ``revert_backoff_s``); the bounds (``max_id_step``, ``max_weights_bytes``, with the
        ``k`` best checkpoints' weights never evicted); and the revert cap
        (``max_reverts_per_checkpoint``: ours, 0 the paper's rule; a checkpoint reverted to
        this many times is *retired*, left out of every later test and never a target again,
        so that a checkpoint whose restored policy falls back in training every time does not
        pin the learner to it; the counts are journaled, so a restart keeps them). The node
        replaces :attr:`config` when a runtime parameter is set; it applies from the next
        message on.
    :param store: Where to persist the history (scoped to the run), or None for memory only.
    :param writer: The :class:`~.journal.Writer` that does the store's writes; None: writes
        happen at once, in the caller (tests).
    :param run_id: The trainer run this history belongs to.
    :param logger: Where problems found while loading the store go.
    """

    def __init__(self, namespace: str, config: Optional[SupervisorConfig] = None, *,
                 store: Optional[HistoryStore] = None, writer: Optional[Writer] = None,
                 run_id: str = '', logger=None):
        self.namespace = namespace
        self.run_id = run_id
        #: The settings in force (frozen; replaced as a whole when a parameter is set).
        self.config = config if config is not None else SupervisorConfig()
        self.store = store
        #: Accepted reverts by target checkpoint id (for the revert cap).
        self.reverts_to: Dict[int, int] = {}
        self._log = logger or logging.getLogger('ctrlz_ros.core.supervision')
        self.writer = writer if writer is not None or store is None else Writer(
            self._log, threaded=False)
        self.history = _history(self.config)
        #: Checkpoint bytes by id, when no store holds them (the store keeps them on disk).
        self._blobs: Dict[int, bytes] = {}
        #: Size of the weights held (memory or disk) by id.
        self._weights: Dict[int, int] = {}
        #: Content sha256 of the weights received, by id: every revert request names its
        #: target's, so that a trainer that no longer holds it can fetch and verify it.
        self._sha256: Dict[int, str] = {}
        #: The env step of each checkpoint's metadata (``ctrlz.env_step``) until its
        #: evaluation, which carries none on the wire, takes it into the record.
        self._env_steps: Dict[int, int] = {}
        for name in _COUNTERS:
            setattr(self, name, 0)
        self.last_decision: Optional[Decision] = None
        self.last_revert_target: Optional[int] = None
        self.last_problem = ''
        self.last_evaluation_stamp: Optional[float] = None
        #: Monotonic times of the last evaluations, for the automatic stale time.
        self._stamps = collections.deque(maxlen=8)
        self.gave_up = False
        #: The trainer's word that the run is over (its message), or None.
        self.finished: Optional[str] = None
        self.plan: Optional[RevertPlan] = None
        #: The newest evaluation when it jumped past the one before: ``(id, id before or -1,
        #: ids counted missed)``, and the evaluations seen since below it (see RETRACT_AFTER).
        self._jump: Optional[tuple] = None
        self._behind, self._behind_last = 0, -1
        self._seq = 0
        self._journal_lines = 0
        self._journal_path = None
        #: Ids whose evaluation is a file of the per-file layout (stores of earlier versions).
        self._legacy_files = set()
        #: Wall time of the last persisted change (loaded), to find the newest run.
        self.state_updated = 0.0
        if store is not None:
            self._load()

    # -- persistence ------------------------------------------------------------------------

    def _load(self):
        directory = self.store.namespace_dir(self.namespace)
        journaled, journal_state, self._seq, more, self._journal_lines = load_journal(directory)
        # The journal's records are evaluations too: their blobs are no "blob without one".
        records, with_checkpoint, problems = self.store.load(self.namespace, journaled)
        state = self.store.load_state(self.namespace)
        for problem in problems + more:
            self._log.warning(f'{self.namespace or "/"}: store: {problem}')
        merged = {r.checkpoint_id: r for r in records}
        self._legacy_files = set(merged)
        merged.update(journaled)
        if journal_state is not None:
            state = journal_state
        # The highest id ever seen, so that an id evicted before the restart stays refused.
        last_id = state.get('last_id')
        self.history = History.from_records(
            merged.values(), self.history.retention, self.history.k,
            max_records=self.history.max_records,
            last_id=last_id if isinstance(last_id, int) and last_id >= 0 else None)
        for cid in set(with_checkpoint) & set(self.history.ids()):
            try:
                self._weights[cid] = self.store.checkpoint_path(self.namespace, cid).stat().st_size
            except OSError:
                pass
        for name in _COUNTERS:
            value = state.get(name, 0)
            setattr(self, name, int(value) if isinstance(value, int) and value >= 0 else 0)
        self.reverts_to = reverts_to_from_state(state.get('reverts_to'), self.history)
        target = state.get('last_revert_target')
        self.last_revert_target = target if isinstance(target, int) else None
        self.gave_up = state.get('gave_up') is True
        jump = state.get('jump')
        if isinstance(jump, list) and len(jump) == 3 and all(
                isinstance(v, int) and not isinstance(v, bool) for v in jump) \
                and jump[0] == self.history.last_id:
            self._jump = tuple(jump)
            self._behind_last = jump[1]
        updated = state.get('updated', 0.0)
        self.state_updated = float(updated) if isinstance(updated, (int, float)) else 0.0
        if isinstance(state.get('plan'), dict):
            self.plan = RevertPlan.from_state(state['plan'])
            if self.plan is not None:
                self.plan.resumed = True
                self._log.warning(
                    f'{self.namespace or "/"}: resuming the revert to checkpoint '
                    f'{self.plan.target_id} decided before the restart')
        if merged:
            self._log.info(
                f'{self.namespace or "/"}: resumed {len(self.history)} checkpoints '
                f'(latest {self.history.last_id}, {len(self._weights)} with weights, '
                f'{self.reverts} reverts) from {directory}')

    def state(self) -> dict:
        """:return: Everything a journal line holds besides the record: counters, plan."""
        state = {name: getattr(self, name) for name in _COUNTERS}
        state.update(last_revert_target=self.last_revert_target,
                     reverts_to={str(c): n for c, n in sorted(self.reverts_to.items())},
                     last_id=self.history.last_id,
                     gave_up=self.gave_up, run_id=self.run_id, updated=time.time(),
                     jump=None if self._jump is None else list(self._jump),
                     plan=None if self.plan is None else self.plan.to_state())
        return state

    def _journal(self, record_json: Optional[str] = None, delete=None,
                 urgent: bool = False) -> int:
        """
        Queue one journal line with the current state; :return: its ticket (0: no store).

        :param urgent: A revert plan waits for this line: the writer goes at once.
        """
        if self.store is None:
            return 0
        self._seq += 1
        self._journal_lines += 1
        if self._journal_path is None:  # computed once: this runs per message
            self._journal_path = self.store.namespace_dir(self.namespace) / JOURNAL
        ticket = self.writer.append(self._journal_path,
                                    encode_line(self._seq, self.state(), record_json, delete),
                                    urgent)
        if self._journal_lines > 2 * len(self.history) + 1000:
            ticket = self._compact(self._journal_path.parent, urgent)
        return ticket

    def _compact(self, directory, urgent: bool = False) -> int:
        # Drops, evictions and pools leave lines that no longer matter: rewrite the live ones.
        self._seq += 1
        lines = [encode_line(self._seq, self.state(), encode_record(r))
                 for r in self.history.records()] or [encode_line(self._seq, self.state())]
        self._journal_lines = len(lines)
        return self.writer.put(directory / JOURNAL, b''.join(lines), urgent)

    def _save_state(self) -> int:
        return self._journal()

    def _forget(self, checkpoint_id: int):
        self._forget_checkpoint(checkpoint_id)
        self.reverts_to.pop(checkpoint_id, None)
        if checkpoint_id in self._legacy_files:  # a file of the per-file layout
            self._legacy_files.discard(checkpoint_id)
            self.writer.delete(self.store.evaluation_path(self.namespace, checkpoint_id))

    # -- inputs -----------------------------------------------------------------------------

    def drop(self, reason: str) -> Dropped:
        """Count (and persist the count of) a refused message; return the exception for it."""
        self.dropped += 1
        self.last_problem = clip(reason, 400)
        self._journal()
        return Dropped(reason)

    # Long on purpose: validate, decide, then change memory: one order, read in one place.
    def on_evaluation(self, evaluation: Evaluation, stamp: float = 0.0,
                      env_step: Optional[int] = None,
                      record_decision: Optional[Callable[[Decision], None]] = None) -> Decision:
        """
        Record one evaluation and run the continual-improvement test on it.

        The current evaluation is compared against every earlier checkpoint, then added to the
        history. A revert decision becomes :attr:`plan` (replacing a plan not yet in flight: a
        newer evaluation supersedes an older verdict). Everything is validated (and the
        stored form encoded) before anything changes; then memory changes and the journal
        line is queued.

        :param record_decision: Called with the final decision before its journal line is
            queued (the node queues the decision row there, on the same writer): the row is
            durable before the plan it causes (the plan's line is a barrier, see
            :meth:`~.journal.Writer.append`).
        :raises Dropped: For a duplicate, out-of-order, too far ahead or invalid evaluation;
            nothing is changed but the drop counter.
        """
        cid = evaluation.checkpoint_id
        if env_step is None:
            env_step = self._env_steps.get(cid)
        if evaluation.reevaluation:
            raise self.drop(f'evaluation of checkpoint {cid} dropped: it is re-evaluation '
                            f'{evaluation.reevaluation} (use on_reevaluation)')
        returns = np.asarray(evaluation.returns, dtype=np.float64)
        if cid in self.history and np.array_equal(self.history.get(cid).returns, returns):
            raise Dropped(f'evaluation of checkpoint {cid} already recorded', replay=True)
        last = self.history.last_id
        if self._jump is not None and last is not None and cid < last \
                and self._behind_jump(cid):
            self._retract_jump()
            last = self.history.last_id
        try:
            self.history.check_new(cid)
            if last is not None and cid - last > self.config.max_id_step:
                raise HistoryError(f'checkpoint {cid} jumps {cid - last} ids past the last one '
                                   f'({last}); at most {self.config.max_id_step} allowed')
            decision = decide(cid, returns, self.history, test=self.config.test,
                              threshold=self.config.threshold, retired=self.retired(),
                              ties=self.config.ties)
            # The stored form, encoded before anything changes (it must not fail later);
            # the mean is the decision's, computed once by the same moments().
            record_json = encode_document(cid, returns, decision.current_mean, env_step,
                                          stamp) if self.store is not None else None
        except DuplicateCheckpointError as exc:
            raise self.drop(f'evaluation dropped: {exc} (with different returns)') from None
        except (HistoryError, ReturnsError, ValueError, TypeError) as exc:
            raise self.drop(f'evaluation dropped: {exc}') from None
        # Validated: from here on only memory changes, then the journal line is queued.
        retired = self.retired()
        evicted = self.history.add(cid, returns, env_step=env_step, stamp=stamp)
        if evicted and self.history.bounded_out == 1 and self.history.retention == 'all':
            self._log.warning(
                f'{self.namespace or "/"}: the history holds max_history '
                f'{self.history.max_records} checkpoints: from now on the one with the lowest '
                'mean return leaves the test as each new one comes (max_history 0: no bound)')
        self._env_steps.pop(cid, None)
        if decision.revert and decision.target_id in evicted:
            # best_k evicted the target in this very step: judge against what is kept, so the
            # decision (its row, its message) never names a target that cannot be planned.
            decision = decide(cid, returns, self.history, test=self.config.test,
                              threshold=self.config.threshold, retired=retired | set(evicted),
                              ties=self.config.ties)
        self.evaluations += 1
        # Ids of a run start at 0: a gap was lost on the way (DDS depth, a burst), or came
        # before this supervisor joined and beyond the replay depth. At most max_id_step per
        # gap: a forged first id of 10^18 is no 10^18 evaluations missed.
        gap = min(cid - (last + 1 if last is not None else 0), self.config.max_id_step)
        self.missed_evaluations += gap
        self._jump = (cid, -1 if last is None else last, gap) if gap > 0 else None
        self._behind, self._behind_last = 0, -1 if last is None else last
        self.last_evaluation_stamp = stamp
        self._stamps.append(stamp)
        self.last_decision = decision
        for old in evicted:
            self._forget(old)
        # A plan once sent (or resumed after a restart, killed before its answer) may have
        # been applied: it stays until the trainer answers (a repeat is answered as done), never
        # superseded or replaced, so the supervisor's revert count stays the trainer's. A plan
        # not sent yet gives way to the newer evaluation.
        busy = self.plan is not None and (self.plan.attempts > 0 or self.plan.resumed)
        if self.plan is not None and not busy:
            self._log.info(
                f'{self.namespace or "/"}: revert to {self.plan.target_id} superseded by the '
                f'evaluation of checkpoint {cid}')
            self.plan = None
        if decision.revert and decision.target_id is not None and not busy \
                and decision.target_id not in evicted:  # best_k: never a target just evicted
            self.plan = RevertPlan(target_id=decision.target_id, rho=decision.min_rho,
                                   reason=decision.reason, trigger_id=cid,
                                   sha256=self.checkpoint_sha256(decision.target_id))
        if record_decision is not None:
            try:
                record_decision(decision)
            except Exception as exc:  # the record is the node's; the history must go on
                self._log.error(f'{self.namespace or "/"}: recording the decision on '
                                f'{cid}: {type(exc).__name__}: {clip(exc)}')
        # With best_k, a checkpoint worse than all k kept ones is evicted at once.
        planned = self.plan is not None and self.plan.trigger_id == cid
        ticket = self._journal(record_json if cid in self.history else None, evicted,
                               urgent=planned)
        if planned:
            self.plan.ticket = ticket
        if cid in self._blobs and cid in self.history and self.store is not None:
            self.writer.put(self.store.checkpoint_path(self.namespace, cid), self._blobs.pop(cid))
        self._bound_weights()
        return decision

    def _behind_jump(self, cid: int) -> bool:
        """:return: Whether ``cid``, below the last id, is the evaluation that retracts the jump
            to it (counting it when it continues from before the jump)."""
        jump_id, before, _ = self._jump
        if before < cid < jump_id and cid > self._behind_last:
            self._behind += 1
            self._behind_last = cid
        return self._behind >= RETRACT_AFTER

    def _retract_jump(self) -> None:
        # The stream went on from before the jump: the jumped-to id was not its (forged, or a
        # trainer that restarted its ids without a new run id). Taken back, and journaled.
        jump_id, before, gap = self._jump
        self._jump = None
        if self.plan is not None and self.plan.trigger_id == jump_id \
                and not (self.plan.attempts or self.plan.resumed):
            self.plan = None
        held = jump_id in self.history
        self.history.retract_last(jump_id, None if before < 0 else before)
        self._forget(jump_id)
        self.evaluations -= 1
        self.missed_evaluations = max(0, self.missed_evaluations - gap)
        self._log.warning(
            f'{self.namespace or "/"}: checkpoint {jump_id} taken back: {RETRACT_AFTER} '
            f'evaluations since came below it, in order, after {before} (a forged id ahead?)')
        self._journal(delete=[jump_id] if held else None)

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
            old = self.history.get(cid)
            combined = validate_returns(np.concatenate([old.returns,
                                                        validate_returns(evaluation.returns)]))
            if self.store is not None:  # checked before the history changes
                encode_record(Record.from_returns(cid, combined))
            record = self.history.pool(cid, evaluation.returns)
        except (ReturnsError, ValueError) as exc:
            raise self.drop(f're-evaluation dropped: {exc}') from None
        self.reevaluations += 1
        self._journal(encode_record(record) if self.store is not None else None)
        return record
