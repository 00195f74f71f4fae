"""A trainer's bounded history of its own checkpoints: the revert targets it can restore.

Pure Python: used by the ctrlz trainer and by :class:`ctrlz_msgs_py.client.TrainerLink`.
"""

import math
from typing import Dict, List, NamedTuple, Optional


class LocalCheckpoint(NamedTuple):
    """One of the trainer's own checkpoints."""

    checkpoint_id: int
    blob: bytes          #: the encoded checkpoint (safetensors)
    sha256: str          #: its content hash (``CheckpointMeta.sha256``)
    mean_return: float   #: mean of its evaluation returns
    env_step: int


class LocalCheckpoints:
    """
    The trainer's bounded history of its checkpoints, the possible revert targets.

    The paper: "where storage is a concern ... storing only a small number of the best previous
    networks". Over ``max_count``, the entry with the lowest mean evaluation return (the oldest
    among equals) is dropped, never the newest: it is the policy just evaluated, which the
    supervisor may not have judged yet. Not thread-safe by itself (the loop locks it).
    """

    def __init__(self, max_count: int):
        if max_count < 1:
            raise ValueError(f'max_count must be >= 1, got {max_count}')
        self.max_count = max_count
        self._entries: Dict[int, LocalCheckpoint] = {}
        self._newest: Optional[int] = None

    def add(self, entry: LocalCheckpoint) -> List[int]:
        """:return: The ids evicted to stay within the bound."""
        self._entries[entry.checkpoint_id] = entry
        self._newest = entry.checkpoint_id
        evicted = []
        while len(self._entries) > self.max_count:
            def rank(e: LocalCheckpoint):
                value = e.mean_return
                return (-math.inf if math.isnan(value) else value, e.checkpoint_id)
            worst = min((e for e in self._entries.values() if e.checkpoint_id != self._newest),
                        key=rank)
            del self._entries[worst.checkpoint_id]
            evicted.append(worst.checkpoint_id)
        return evicted

    def get(self, checkpoint_id: int) -> Optional[LocalCheckpoint]:
        return self._entries.get(checkpoint_id)

    def __contains__(self, checkpoint_id) -> bool:
        return checkpoint_id in self._entries

    def __len__(self) -> int:
        return len(self._entries)

    def ids(self) -> List[int]:
        return sorted(self._entries)

    def describe_ids(self) -> str:
        """:return: The ids as ranges, e.g. ``'0-3, 5, 7-12'``, or ``'none'``."""
        ids = self.ids()
        if not ids:
            return 'none'
        parts, start, prev = [], ids[0], ids[0]
        for i in ids[1:] + [None]:
            if i is not None and i == prev + 1:
                prev = i
                continue
            parts.append(str(start) if start == prev else f'{start}-{prev}')
            if i is not None:
                start = prev = i
        return ', '.join(parts)
