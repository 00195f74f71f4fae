"""The checkpoints' weights one supervised run holds (a part of :class:`~.supervision.Supervision`).

:class:`HoldingWeights` takes a checkpoint's safetensors bytes in (verified, never unpickled),
keeps them in memory or in the store, bounds what is held (``max_weights_bytes``, the ``k``
best and a planned revert's target never evicted) and gives them back, with their sha256, when
a revert names them. Pure: no rclpy, no torch.
"""

from typing import Optional

from ctrlz_msgs_py.codec import (
    CheckpointError, CheckpointMeta, decode_checkpoint_meta, verify_checkpoint,
)

from .checkpoint_record import Dropped

__all__ = ['HoldingWeights']


class HoldingWeights:
    """
    The weight-holding methods of :class:`~.supervision.Supervision`.

    They use its ``_blobs`` (bytes by id, when no store holds them), ``_weights`` (size held by
    id), ``_sha256`` (content hash by id) and ``_env_steps`` (a checkpoint's env step until its
    evaluation comes), besides its history, store, writer and config.
    """

    def _forget_weights(self, checkpoint_id: int):
        self._blobs.pop(checkpoint_id, None)
        if self._weights.pop(checkpoint_id, None) is not None and self.store is not None:
            self.writer.delete(self.store.checkpoint_path(self.namespace, checkpoint_id))

    def _forget_checkpoint(self, checkpoint_id: int):
        # Weights and the hash that names them: a checkpoint no longer held at all. (Evicting
        # weights keeps the hash: a revert to the checkpoint still names it.)
        self._forget_weights(checkpoint_id)
        self._sha256.pop(checkpoint_id, None)

    def on_checkpoint(self, label_id: int, blob: bytes,
                      verified: Optional[CheckpointMeta] = None) -> int:
        """
        Record a checkpoint's weights.

        :param label_id: The id in the message label; must match the metadata.
        :param blob: The safetensors bytes; validated and verified (sha256, hashed from the
            bytes themselves: no copy, no arrays), never unpickled.
        :param verified: What :func:`~ctrlz_msgs_py.codec.verify_checkpoint` returned for
            ``blob``, when the caller has already verified it (the node does, to find the
            run): it is not hashed twice.
        :return: The checkpoint id.
        :raises Dropped: For garbage, a mismatched id, an id that is neither in the history
            nor newer than it (within ``max_id_step``), or a second blob for the same id.
        """
        try:
            meta = verified if verified is not None else verify_checkpoint(blob)
        except CheckpointError as exc:
            raise self.drop(f'checkpoint dropped: {exc}') from None
        cid = meta.checkpoint_id
        if cid != label_id:
            raise self.drop(f'checkpoint dropped: label says {label_id}, metadata says {cid}')
        if cid in self._weights:
            raise Dropped(f'checkpoint {cid} already stored', replay=True)
        last = self.history.last_id
        if cid not in self.history and last is not None and cid <= last:
            raise self.drop(
                f'checkpoint {cid} dropped: it is not in the history (evicted, or older than '
                f'the latest evaluation {last} without one of its own)')
        if last is not None and cid - last > self.config.max_id_step:
            raise self.drop(f'checkpoint {cid} dropped: {cid - last} ids past the last '
                            f'evaluation ({last}); at most {self.config.max_id_step} allowed')
        if cid in self.history and self.store is not None:
            self.writer.put(self.store.checkpoint_path(self.namespace, cid), bytes(blob))
        else:
            # No store, or weights ahead of their evaluation: hold the bytes in memory.
            self._blobs[cid] = bytes(blob)
        self._weights[cid] = len(blob)
        self._sha256[cid] = meta.sha256
        # Reverts the trainer applied that no supervisor decided (ctrlz revert), as it counts
        # them; they count among the reverts (status). Only ever up within a run.
        manual = meta.extra.get('manual_reverts', '')
        if manual.isascii() and manual.isdigit() and len(manual) < 19:
            self.manual_reverts = max(self.manual_reverts, int(manual))
        if cid not in self.history:  # its evaluation is still to come
            self._env_steps[cid] = meta.env_step
            for old in [c for c in self._env_steps if c < cid - self.config.max_id_step]:
                del self._env_steps[old]  # weights whose evaluation never came
        self._trim_early_blobs()
        self._bound_weights()
        return cid

    def _trim_early_blobs(self, keep: int = 8):
        # Weights whose evaluation never comes must not pile up.
        early = sorted(c for c in self._blobs if c not in self.history)
        for cid in early[:-keep] if len(early) > keep else []:
            self._forget_checkpoint(cid)

    @property
    def weights_bytes(self) -> int:
        """Bytes of weights held (in memory without a store, on disk with one)."""
        return sum(self._weights.values())

    def _bound_weights(self):
        total = self.weights_bytes
        if total <= self.config.max_weights_bytes:
            return
        best = sorted(self.history.records(), key=lambda r: (r.mean, r.checkpoint_id))
        keep_best = self.config.k
        keep = {r.checkpoint_id for r in best[-keep_best:]} if keep_best else set()
        if self.plan is not None:
            keep.add(self.plan.target_id)
        for cid in sorted(self._weights):  # oldest first
            if total <= self.config.max_weights_bytes:
                break
            if cid in keep or cid not in self.history:
                continue
            total -= self._weights[cid]
            self._forget_weights(cid)
            self.weights_evicted += 1

    def release_weights(self) -> None:
        """Forget every weight held (the run is no longer supervised)."""
        for cid in list(self._weights):
            self._forget_weights(cid)

    def has_weights(self, checkpoint_id: int) -> bool:
        """:return: Whether the supervisor holds this checkpoint's weights."""
        return checkpoint_id in self._weights

    def checkpoint_sha256(self, checkpoint_id: int) -> str:
        """:return: The content sha256 of a checkpoint's weights held or received ('' if none)."""
        sha256 = self._sha256.get(checkpoint_id)
        if sha256 is None and self.store is not None and checkpoint_id in self._weights:
            # Loaded from the store (durable before the restart): read once, when a revert
            # needs it, rather than every stored file at start-up.
            try:
                path = self.store.checkpoint_path(self.namespace, checkpoint_id)
                sha256 = decode_checkpoint_meta(path.read_bytes()).sha256
            except (OSError, CheckpointError):
                return ''
            self._sha256[checkpoint_id] = sha256
        return sha256 or ''

    def checkpoint_bytes(self, checkpoint_id: int) -> Optional[bytes]:
        """:return: The stored weights of a checkpoint, or None."""
        if checkpoint_id in self._blobs:
            return self._blobs[checkpoint_id]
        if self.store is not None and checkpoint_id in self._weights:
            self.writer.flush()
            try:
                return self.store.checkpoint_path(self.namespace, checkpoint_id).read_bytes()
            except OSError:
                return None
        return None
