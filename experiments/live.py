"""A live view of one running pair: one updating progress line (steps, steps/s, last return,
checkpoint, reverts) from the trainer's episodes.csv, and the supervisor's decisions (from its
store's decisions.csv) and the reverts applied on lines of their own as they happen. Files
only, no log text: a failed run's log tails are shown by the caller."""

from collections import deque
from pathlib import Path
import shutil
import sys
import time

from ctrlz_msgs_py.records import DecisionRecord
from ctrlz_ros.core.decision_log import DECISIONS, parse_lines

from experiments.episodes import EpisodeTail
from experiments.files import Tail

#: steps/s is measured over this many seconds of the episodes.csv's growth.
RATE_WINDOW_S = 10.0


class Live:
    """Call :meth:`tick` while the pair runs (``run_pair``'s ``on_tick``), :meth:`finish` after."""

    def __init__(self, label: str, run_dir: Path, total_steps: int, supervised: bool):
        self.label, self.run_dir, self.total = label, Path(run_dir), total_steps
        self.tty = sys.stdout.isatty()
        self.decisions = Tail(self.run_dir / 'supervisor' / DECISIONS) if supervised else None
        self.episodes = EpisodeTail(self.run_dir / 'episodes.csv')
        self.step = 0
        self.last_return = None
        self.checkpoint = None
        self.reverts = 0
        self.t0 = time.monotonic()
        self.samples = deque([(self.t0, 0)])  # (time, env step): the steps/s window
        self.last_print = 0.0
        self.width = shutil.get_terminal_size((100, 20)).columns

    def _event(self, text: str) -> None:
        """A line of its own, above the progress line."""
        if self.tty:
            sys.stdout.write('\r' + ' ' * (self.width - 1) + '\r')
        print(text, flush=True)

    def tick(self) -> None:
        # The supervisor first: its decision comes before the revert the trainer applies.
        if self.decisions is not None:
            for decision in parse_lines(self.decisions.lines()):
                self._event(decision_line(decision))
        for row in self.episodes.rows():
            self.step = max(self.step, row.env_step)
            self.checkpoint = row.checkpoint if row.checkpoint >= 0 else None
            if row.phase == 'train':
                self.last_return = row.return_
            if row.reverted:
                self.reverts += 1
                self._event(f'  trainer: revert applied at step {row.env_step - row.length}: '
                            f'back to checkpoint {row.checkpoint}')
        self._show()

    def _rate(self) -> float:
        now = time.monotonic()
        self.samples.append((now, self.step))
        while len(self.samples) > 2 and now - self.samples[1][0] >= RATE_WINDOW_S:
            self.samples.popleft()
        (t_old, s_old), (t_new, s_new) = self.samples[0], self.samples[-1]
        return (s_new - s_old) / (t_new - t_old) if t_new > t_old else 0.0

    def _show(self, final: bool = False) -> None:
        elapsed = time.monotonic() - self.t0
        text = (f'{self.label}: step {self.step}/{self.total} '
                f'({100 * self.step / max(1, self.total):.0f}%) | {self._rate():.0f} steps/s | '
                'last return ' + ('-' if self.last_return is None else f'{self.last_return:.1f}')
                + ' | checkpoint ' + ('-' if self.checkpoint is None else str(self.checkpoint))
                + f' | reverts {self.reverts} | {elapsed:.0f} s')
        if self.tty:
            sys.stdout.write('\r' + text[:self.width - 1].ljust(self.width - 1))
            if final:
                sys.stdout.write('\n')
            sys.stdout.flush()
        elif final or time.monotonic() - self.last_print >= 10.0:
            self.last_print = time.monotonic()
            print(text, flush=True)

    def finish(self) -> None:
        self.tick()
        self._show(final=True)


def decision_line(d: DecisionRecord) -> str:
    """:return: The line the live view shows for one decision of the supervisor."""
    text = (f'  supervisor: checkpoint {d.checkpoint} (mean {d.mean:.2f}, {d.returns} returns): '
            f'{d.reason}')
    return text + (f' -> REVERT to checkpoint {d.target}' if d.revert else '')
