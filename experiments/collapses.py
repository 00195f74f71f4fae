"""Collapses of a learning curve, and whether the run recovered from each (study (d)).

Definition (fixed in ``docs/results/collapse/PREREGISTRATION.md``): a run's moving average over
:data:`WINDOW` training episodes **collapses** when it falls below half of its running maximum,
once that running maximum has reached the environment's floor (:data:`FLOORS`). The collapse ends,
**recovered**, when the moving average is back within 10% of the running maximum it had at the
collapse, after that many env steps; one that has not ended by the end of the run is not
recovered. The next collapse can begin only after the previous one ended.
"""

from dataclasses import dataclass
from typing import List, Optional

import numpy as np

from experiments.episodes import Episodes, running_mean

#: Training episodes in the moving average (the paper's N).
WINDOW = 30
#: The share of the running maximum below which the moving average has collapsed.
DROP = 0.5
#: The share of the level before the collapse that counts as recovered.
RECOVERED = 0.9
#: Per environment (the name without its version): the running maximum a learner must have
#: reached before a fall counts as a collapse. InvertedPendulum returns 1 per step balanced
#: (1,000 at most); Hopper about 1 per step alive plus its forward speed.
FLOORS = {'InvertedPendulum': 100.0, 'Hopper': 500.0}


@dataclass(frozen=True)
class Collapse:
    """One collapse of a run."""

    step: int                 #: env step of the training episode where it began
    level: float              #: the running maximum at the collapse
    recovered_after: Optional[int]  #: env steps until recovered; None: not by the end


def floor_for(env: str) -> Optional[float]:
    """:return: The floor of ``env`` (``InvertedPendulum-v5`` -> 100), None without one."""
    return FLOORS.get(env.split('-v')[0].split('/')[-1])


def collapses(ep: Episodes, floor: float, window: int = WINDOW) -> List[Collapse]:
    """:return: The collapses of the training curve of ``ep``, in order."""
    train = ep.train
    steps = ep.env_step[train]
    curve = running_mean(ep.return_[train], window)
    found: List[Collapse] = []
    peak = -np.inf
    start = None  # index where the open collapse began
    for i, value in enumerate(curve):
        if start is None:
            peak = max(peak, value)
            if peak >= floor and value < DROP * peak:
                start = i
        elif value >= RECOVERED * peak:
            found.append(Collapse(int(steps[start]), float(peak),
                                  int(steps[i] - steps[start])))
            start = None
            peak = max(peak, value)
    if start is not None:
        found.append(Collapse(int(steps[start]), float(peak), None))
    return found


def final_return(ep: Episodes, last_steps: int = 30_000) -> float:
    """:return: The mean training-episode return over the run's last ``last_steps`` env steps
    (NaN without any)."""
    if not len(ep):
        return float('nan')
    keep = ep.train & (ep.env_step > ep.env_step[-1] - last_steps)
    return float(ep.return_[keep].mean()) if keep.any() else float('nan')
