"""A budget of log lines per second, per key: the supervisor's per-evaluation lines.

A trainer evaluates every few seconds, and every evaluation gets its line. A burst (thousands
per second) would make the log the supervisor's main cost: rclpy looks up the calling frame
of every line it emits (``inspect``, file stats), a third of a millisecond here, besides the
formatting and the output. Over budget, lines are counted, not written, and the next line
written says how many were left out. Every decision is kept all the same, on
``<ns>/ctrlz/decision`` and in ``decisions.csv``.

Pure standard library: no rclpy, no torch.
"""

from typing import Dict, List


class LineBudget:
    """
    At most ``per_s`` lines per key in each second (a fixed window, on the caller's clock).

    :param per_s: Lines allowed per key per window, >= 1.
    :param window_s: The window, in seconds.
    """

    def __init__(self, per_s: int = 10, window_s: float = 1.0):
        self.per_s = per_s
        self.window_s = window_s
        #: key -> [window start, lines written in it, lines left out since the last one]
        self._windows: Dict[str, List[float]] = {}

    def take(self, key: str, now: float) -> int:
        """
        Ask to write one line for ``key`` at ``now``.

        :return: -1 when over budget (the line is counted as left out: do not write it);
            else the number of lines left out before it (0 mostly), to say so in it.
        """
        window = self._windows.get(key)
        if window is None:
            window = self._windows[key] = [now, 0, 0]
        elif now - window[0] >= self.window_s:
            window[0], window[1] = now, 0
        if window[1] >= self.per_s:
            window[2] += 1
            return -1
        window[1] += 1
        skipped, window[2] = window[2], 0
        return int(skipped)

    def left_out(self, key: str, now: float) -> int:
        """
        :return: How many lines of ``key`` were left out and not yet reported, once their
            window is over (0 before), and forget them: for a summary line after a burst that
            no later line reports.
        """
        window = self._windows.get(key)
        if window is None or not window[2] or now - window[0] < self.window_s:
            return 0
        skipped, window[2] = window[2], 0
        return int(skipped)
