"""The revert half of :class:`~ctrlz_msgs_py.client.TrainerLink`: its revert service, the
reverts the learning loop takes and confirms, the targets fetched from the supervisor, and a
resume.

The service (``_on_revert``) runs on the node's executor and only schedules, into the link's
:class:`~ctrlz_msgs_py.retention.RevertTargets`; the learning loop takes the revert at an
episode boundary (the paper: never mid-episode) and confirms it after checking that the
restore is bitwise. Kept apart from the publishing half so that each reads top to bottom.
"""

import math
import threading
from typing import Any, Dict, Mapping, NamedTuple, Optional, Tuple

import numpy as np

from .codec import content_sha256, decode_checkpoint, decode_checkpoint_meta
from .convert import revert_request_from_srv, revert_result_to_srv
from .fetching import Fetched, FetchRequest
from .records import clip, ContractError, RevertResult
from .retention import LocalCheckpoint


class Revert(NamedTuple):
    """A revert the supervisor asked for, ready to restore."""

    checkpoint_id: int
    #: The checkpoint's learning state, by name (decoded and sha256-verified).
    tensors: Dict[str, np.ndarray]
    sha256: str
    reason: str
    #: A resume from the supervisor (:meth:`TrainerLink.resume`), not a revert.
    resumed: bool = False


class LinkReverts:
    """
    The revert side of a :class:`~ctrlz_msgs_py.client.TrainerLink`, one part of it: it uses
    the attributes the link's ``__init__`` sets (``targets``, ``key``, ``namespace``,
    ``run_id``, ``checkpoint_id``, ``next_checkpoint_id``, ``reverts``, ``decisions``,
    ``fetcher`` and ``_log``).
    """

    @property
    def pending_revert(self) -> Optional[int]:
        """The id of the revert scheduled and not yet taken, if any."""
        return self.targets.pending

    def take_revert(self) -> Optional[Revert]:
        """
        Take the scheduled revert, if any, to restore now (call it at an episode boundary).

        :return: The checkpoint's state, decoded and verified, or None.
        """
        pending = self.targets.take()
        if pending is None:
            return None
        entry, reason = pending
        return Revert(entry.checkpoint_id, decode_checkpoint(entry.blob).tensors, entry.sha256,
                      reason)

    def confirm_restored(self, revert: Revert, restored_tensors: Mapping[str, Any]) -> None:
        """
        Record that ``revert`` was restored, after checking that the learner's state now
        hashes to the checkpoint's sha256 (a bitwise restore).

        :raises RuntimeError: If the restored state differs from the checkpoint.
        """
        restored = content_sha256(restored_tensors)
        if restored != revert.sha256:
            raise RuntimeError(f'restore of checkpoint {revert.checkpoint_id} is not exact: '
                               f'sha256 {restored[:12]}... != {revert.sha256[:12]}...')
        self.targets.restored(revert.checkpoint_id)
        self.checkpoint_id = revert.checkpoint_id
        if revert.resumed:
            self._log.info(f'resumed: checkpoint {revert.checkpoint_id} restored (state sha256 '
                           f'{restored[:16]} verified)')
            return
        self.reverts += 1
        self._log.warning(f'revert applied: checkpoint {revert.checkpoint_id} restored '
                          f'(state sha256 {restored[:16]} verified)')

    def request_revert(self, checkpoint_id: int, sha256: str = '',
                       reason: str = '', trigger_id: int = -1) -> Tuple[bool, str]:
        """
        Schedule a revert to a local checkpoint (what the service does; thread-safe).

        :return: ``(accepted, reason)``; accepted means scheduled (or already done).
        """
        return self.targets.request(checkpoint_id, sha256, reason, trigger_id)

    def _on_revert(self, request, response):
        # Total: whatever arrives gets an answer, and the executor (and training) goes on.
        # Refusals are throttled in the log so a flood cannot fill it; strings from the
        # network are clipped. One call site per severity: rclpy refuses ("Logger severity
        # cannot be changed between calls") a second severity from the same line.
        try:
            try:
                revert = revert_request_from_srv(request, key=self.key,
                                                 namespace=self.namespace)
            except ContractError as exc:
                self._log.warning(f'revert refused: {clip(exc)}', throttle_duration_sec=1.0)
                return revert_result_to_srv(RevertResult(False, clip(exc)), response)
            if revert.run_id and revert.run_id != self.run_id:
                # A request decided for another run (one before a restart, replayed, or a
                # forged run's): its target is not this run's policy.
                why = (f'the request is for run {clip(revert.run_id, 64)}; this trainer runs '
                       f'{self.run_id}')
                self._log.warning(f'revert refused: {why}', throttle_duration_sec=1.0)
                return revert_result_to_srv(RevertResult(False, why), response)
            ok, reason = self.request_revert(revert.checkpoint_id, revert.sha256,
                                             clip(revert.reason), revert.trigger_id)
            if ok:
                self.decisions.notify()  # a learning loop waiting for this revert goes on
            if not ok and revert.checkpoint_id >= 0 and self._fetch_target(revert):
                reason = (f'checkpoint {revert.checkpoint_id} is not held here: fetching it '
                          f'from the supervisor (ask again)')
        except Exception as exc:
            self._log.error(f'revert refused: {type(exc).__name__}: {clip(exc)}',
                            throttle_duration_sec=1.0)
            return revert_result_to_srv(RevertResult(False, 'internal error'), response)
        why = f' (requested because: {clip(revert.reason)})' if revert.reason else ''
        if ok:
            self._log.warning(
                f'revert to checkpoint {revert.checkpoint_id} accepted: {reason}{why}')
        else:
            self._log.error(
                f'revert to checkpoint {revert.checkpoint_id} refused: {reason}{why}',
                throttle_duration_sec=1.0)
        return revert_result_to_srv(RevertResult(ok, reason), response)

    # -- checkpoints from the supervisor -------------------------------------------------------

    def _fetch_target(self, revert) -> bool:
        """:return: Whether a fetch of a revert target not held here is (now) under way."""
        if (self.fetcher is None or not revert.sha256 or self.targets.get(
                revert.checkpoint_id) is not None or not self.fetcher.available):
            return False
        request = FetchRequest('id', revert.checkpoint_id, self.run_id)

        def done(fetched: Optional[Fetched], why: str):
            if fetched is None or fetched.reply.sha256 != revert.sha256:
                self._log.error(f'checkpoint {revert.checkpoint_id} not fetched: '
                                f'{why or "another sha256 than the revert asked for"}')
                return
            self.targets.adopt(_local_entry(fetched))
            self._log.info(f'checkpoint {revert.checkpoint_id} fetched from the supervisor '
                           f'({fetched.reply.bytes} bytes, sha256 verified)')

        self.fetcher.fetch(request, done)
        return True

    def resume(self, select: str = 'best', timeout_s: float = 60.0) -> Revert:
        """
        Take the supervisor's best (or ``'latest'``) stored checkpoint of this namespace's
        current run to continue from (:meth:`fetch_resume`). Call it before training, then
        restore the tensors and :meth:`confirm_restored`.

        :raises ContractError: If no verified checkpoint arrives within ``timeout_s``.
        """
        fetched = self.fetch_resume(select, timeout_s)
        meta = decode_checkpoint_meta(fetched.blob)
        return Revert(meta.checkpoint_id, decode_checkpoint(fetched.blob).tensors, meta.sha256,
                      f'resume ({select})', resumed=True)

    def fetch_resume(self, select: str = 'best', timeout_s: float = 60.0,
                     stop: Optional[threading.Event] = None) -> Fetched:
        """
        Fetch the checkpoint to resume from; the link takes over that run's id, continues its
        checkpoint ids and keeps the checkpoint as a revert target. Call it from the learning
        loop's thread, not the executor's (it waits for the reply; ``stop`` ends the wait).

        :raises ContractError: If no verified checkpoint arrives within ``timeout_s``.
        """
        if self.fetcher is None:
            raise ContractError('resume needs fetch_missing=True')
        fetched = self.fetcher.fetch_wait(FetchRequest(select), timeout_s, stop)
        entry = _local_entry(fetched)
        self.targets.add(entry)
        self.run_id = fetched.reply.run_id or self.run_id
        self.next_checkpoint_id = fetched.reply.next_checkpoint_id
        # Same run, new process: requests decided on the evaluations before are not replayed.
        self.targets.handled_through(self.next_checkpoint_id - 1)
        self.checkpoint_id = entry.checkpoint_id
        self._log.warning(
            f'resuming run {self.run_id} from checkpoint {entry.checkpoint_id} ({select}, '
            f'{fetched.reply.bytes} bytes, sha256 {entry.sha256[:16]} verified); next '
            f'checkpoint id {self.next_checkpoint_id}')
        return fetched


def _local_entry(fetched: Fetched) -> LocalCheckpoint:
    """:return: A checkpoint sent back by the supervisor as a local revert target."""
    meta = decode_checkpoint_meta(fetched.blob)
    try:
        mean = float(meta.extra.get('mean_return', 'nan'))
    except ValueError:
        mean = math.nan
    return LocalCheckpoint(meta.checkpoint_id, fetched.blob, meta.sha256, mean, meta.env_step)
