"""``ctrlz watch``: a live view of the supervised trainers, with decisions as they happen.

Events come from sources, each a subscription that feeds :class:`DecisionFeed`: the
supervisor's decisions on ``<ns>/ctrlz/decision`` (one line per decision, with its reason), its
``/diagnostics`` (reverts accepted, failures, level changes) and every trainer's evaluations.
A namespace whose decision topic is watched gets its decision lines from there only; without it
(a bare :class:`DecisionFeed`) they are derived from the diagnostics counters.

The backlog: the decision and evaluation topics are transient-local, so a watch that starts
late receives the recent ones at once, from two subscriptions, in no particular order across
them. A message written before its subscription was made is a backlog message: its line shows
the message's own time (the decision's stamp, else the writer's source timestamp; ``earlier``
where neither is known), not the time it arrived, and the backlog is held until it has been
quiet for ``settle_s`` and then printed in time order (an evaluation before the decision on
it), with whatever arrived live meanwhile after it. The two topics come from two processes (the
trainer and the supervisor), discovered at their own times: a namespace whose decisions are
watched and whose held backlog has come from one of its topics only is held up to ``pair_s``
longer for the other, so that a slow discovery does not print the decisions after the
evaluations' backlog (an unsupervised trainer's backlog waits that long).
"""

import datetime
import sys
import threading
import time
from typing import List, Optional, Tuple

from ctrlz_msgs_py import names
from ctrlz_msgs_py.convert import evaluation_from_msg
from ctrlz_msgs_py.diagnostics import decision_from_msg
from ctrlz_msgs_py.listening import DiagnosticsListener
from ctrlz_msgs_py.qos import DECISION_QOS, EVALUATION_QOS
from ctrlz_msgs_py.records import ContractError

from .status import LEVELS, render


def stamp_text(stamp: float, now: Optional[float] = None) -> str:
    """:return: A wall-clock time (seconds since the epoch) as ``HH:MM:SS``, with the date
    in front when it is not today's."""
    when = datetime.datetime.fromtimestamp(stamp)
    today = datetime.datetime.fromtimestamp(time.time() if now is None else now).date()
    return when.strftime('%H:%M:%S' if when.date() == today else '%Y-%m-%d %H:%M:%S')


#: Within one time (or none), a checkpoint's evaluation before its decision, then the rest.
_RANK = {'evaluation': 0, 'decision': 1, 'status': 2}
#: The two backlogs of a namespace whose decisions are watched.
_PAIR = {'evaluation', 'decision'}


class DecisionFeed:
    """Turns successive statuses and evaluations into event lines (pure: no ROS).

    :param clock: The current time as printed (default ``HH:MM:SS``).
    :param settle_s: A backlog is printed once none of it arrived for this long.
    :param pair_s: ... and once each namespace whose decisions are watched has a backlog from
        both of its topics, or this long after the first backlog line was held.
    :param monotonic: The clock for ``settle_s``; ``wall``: for the time of a live event among
        held backlog lines.
    """

    def __init__(self, clock=None, keep: int = 200, settle_s: float = 0.5,
                 monotonic=time.monotonic, wall=time.time, pair_s: float = 5.0):
        self._clock = clock or (lambda: datetime.datetime.now().strftime('%H:%M:%S'))
        self._last = {}
        self._manual = {}
        #: Namespaces whose decisions come from their decision topic.
        self.decision_topics = set()
        self._lock = threading.Lock()
        self.events = []
        self._keep = keep
        self._settle_s = settle_s
        self._monotonic, self._wall = monotonic, wall
        #: Lines held behind a backlog: (sort key, line); the last backlog arrival.
        self._held: List[Tuple[tuple, str]] = []
        self._held_at = self._first_held = 0.0
        self._pair_s = pair_s
        #: namespace -> the kinds ('evaluation', 'decision') of its held backlog lines.
        self._held_kinds = {}
        self._dropped = 0

    def _emit(self, text: str, *, backlog: bool = False, stamp: Optional[float] = None,
              namespace: str = '', checkpoint: int = -1, kind: str = 'status'):
        # Called with the lock held.
        if backlog:
            self._held_at = self._monotonic()
            if not self._held:
                self._first_held = self._held_at
            self._held_kinds.setdefault(namespace, set()).add(kind)
            line = f'{stamp_text(stamp) if stamp else "earlier"} {text}'
        elif self._held:
            stamp = self._wall()  # live, but behind a backlog still held: its turn by time
            line = f'{self._clock()} {text}'
        else:
            self._append(f'{self._clock()} {text}')
            return
        key = (stamp is not None and stamp > 0, stamp or 0.0, namespace, checkpoint,
               _RANK.get(kind, 2), len(self._held))
        self._held.append((key, line))

    def _append(self, line: str):
        self.events.append(line)
        over = len(self.events) - self._keep
        if over > 0:  # the oldest go; drain's positions count every line ever appended
            del self.events[:over]
            self._dropped += over

    def release(self, force: bool = False) -> None:
        """Print the backlog held, in time order, once it has been quiet for ``settle_s``
        (or now, with ``force``)."""
        with self._lock:
            if not self._held or not (force or self._settled()):
                return
            for _, line in sorted(self._held):
                self._append(line)
            self._held = []
            self._held_kinds = {}

    def _settled(self) -> bool:
        # Called with the lock held.
        now = self._monotonic()
        if now - self._held_at < self._settle_s:
            return False
        one_sided = any(ns in self.decision_topics and len(kinds & _PAIR) == 1
                        for ns, kinds in self._held_kinds.items())
        return not one_sided or now - self._first_held >= self._pair_s

    def status(self, status, extra=None) -> None:
        """A supervisor's status for one namespace: emit what changed since the last one."""
        extra = dict(status.extra if extra is None else extra)
        ns = status.namespace or '/'
        manual = extra.get('manual_reverts', '0')
        manual = int(manual) if manual.isascii() and manual.isdigit() else 0
        with self._lock:
            before = self._last.get(status.namespace)
            self._last[status.namespace] = status
            manual_before = self._manual.get(status.namespace, manual)
            self._manual[status.namespace] = manual
            if before is None:
                self._emit(f'{ns}: supervised, {status.checkpoints} checkpoints, '
                           f'{status.reverts} reverts, test {status.test} threshold '
                           f'{status.threshold:g}')
                return
            # The reverts counted: the supervisor's accepted, plus the manual ones applied.
            own = status.reverts - manual > before.reverts - manual_before
            if (status.evaluations > before.evaluations and status.last_checkpoint is not None
                    and status.namespace not in self.decision_topics):
                rho = '-' if status.last_min_rho is None else f'{status.last_min_rho:.3g}'
                verdict = ('REVERT' if own
                           or status.last_revert_target != before.last_revert_target
                           else 'keep')
                self._emit(f'{ns}: decision on checkpoint {status.last_checkpoint}: min rho '
                           f'{rho} vs threshold {status.threshold:g} -> {verdict}')
            if own:
                self._emit(f'{ns}: revert to checkpoint {status.last_revert_target} accepted '
                           f'by the trainer ({status.reverts} so far)')
            if manual > manual_before:
                self._emit(f'{ns}: manual revert applied by the trainer, reported with '
                           f'checkpoint {status.last_checkpoint} ({status.reverts} reverts so '
                           f'far, {manual} manual)')
            if status.failed_reverts > before.failed_reverts:
                problem = extra.get('last_problem', '') or status.message
                self._emit(f'{ns}: revert FAILED ({problem})')
            if status.level != before.level:
                self._emit(f'{ns}: level {LEVELS.get(status.level, status.level)}: '
                           f'{status.message}')

    def evaluation(self, namespace: str, evaluation, *, backlog: bool = False,
                   stamp: Optional[float] = None) -> None:
        """An evaluation a trainer published; ``backlog``: written before the watch
        subscribed, at ``stamp`` (seconds since the epoch, None if unknown)."""
        mean = sum(evaluation.returns) / len(evaluation.returns)
        kind = f're-evaluation {evaluation.reevaluation}' if evaluation.reevaluation else \
            'evaluation'
        with self._lock:
            self._emit(f'{namespace or "/"}: {kind} of checkpoint {evaluation.checkpoint_id}: '
                       f'mean {mean:.2f} over {len(evaluation.returns)} episodes',
                       backlog=backlog, stamp=stamp, namespace=namespace,
                       checkpoint=evaluation.checkpoint_id, kind='evaluation')

    def decision(self, record, *, backlog: bool = False,
                 stamp: Optional[float] = None) -> None:
        """A decision (:class:`~ctrlz_msgs_py.records.DecisionRecord`) from its topic;
        ``backlog`` as for :meth:`evaluation` (its time: the record's stamp, else ``stamp``)."""
        rho = '-' if record.min_rho is None else f'{record.min_rho:.3g}'
        verdict = f'REVERT to checkpoint {record.target}' if record.revert else 'keep'
        with self._lock:
            self._emit(f'{record.namespace or "/"}: decision on checkpoint {record.checkpoint}: '
                       f'min rho {rho} vs threshold {record.threshold:g} -> {verdict} '
                       f'({record.reason})', backlog=backlog,
                       stamp=record.stamp if record.stamp > 0 else stamp,
                       namespace=record.namespace, checkpoint=record.checkpoint,
                       kind='decision')

    def drain(self, since: int, force: bool = False):
        """:return: The lines after position ``since`` and the position after them (the
        backlog released first, when it has settled or ``force``)."""
        self.release(force)
        with self._lock:
            return (self.events[max(0, since - self._dropped):],
                    self._dropped + len(self.events))


def _written(info) -> Optional[float]:
    """:return: A message's source timestamp (seconds since the epoch), if rmw gave one."""
    ns = (info or {}).get('source_timestamp') if isinstance(info, dict) else None
    return ns / 1e9 if ns else None


def _diagnostics_source(session, feed, state):
    state['listener'] = DiagnosticsListener(
        session.node, on_status=lambda s, msg: feed.status(s, {v.key: v.value for v in msg.values}))


def _evaluations_source(session, feed, state):
    from std_msgs.msg import Float64MultiArray
    subscribed = state.setdefault('evaluations', set())
    wanted = state['namespaces'] or session.namespaces()
    for ns in wanted:
        if ns in subscribed:
            continue
        subscribed.add(ns)
        since = time.time()

        def on_msg(msg, info, ns=ns, since=since):
            written = _written(info)
            try:
                feed.evaluation(ns, evaluation_from_msg(msg), stamp=written,
                                backlog=written is not None and written < since)
            except ContractError:
                pass

        session.node.create_subscription(Float64MultiArray, names.evaluation_topic(ns), on_msg,
                                         EVALUATION_QOS)


def _decisions_source(session, feed, state):
    from diagnostic_msgs.msg import DiagnosticStatus
    subscribed = state.setdefault('decisions', set())
    for ns in state['namespaces'] or session.namespaces():
        if ns in subscribed:
            continue
        subscribed.add(ns)
        feed.decision_topics.add(ns)
        since = time.time()

        def on_msg(msg, info, since=since):
            try:
                record = decision_from_msg(msg)
            except ContractError:
                return
            written = _written(info) or record.stamp or None
            feed.decision(record, stamp=written,
                          backlog=written is not None and written < since)

        session.node.create_subscription(DiagnosticStatus, names.decision_topic(ns), on_msg,
                                         DECISION_QOS)


#: Sources set up once; REFRESHED ones are called again as trainers appear on the graph.
SOURCES = (_diagnostics_source,)
REFRESHED = (_decisions_source, _evaluations_source)


def run(args) -> int:
    from .session import ctrl_c_sets, Session, wait
    feed = DecisionFeed()
    live = sys.stdout.isatty() and not args.plain
    with Session('ctrlz_watch') as session:
        state = {'namespaces': [names.normalize_namespace(ns) for ns in args.namespaces]}
        for source in SOURCES + REFRESHED:
            source(session, feed, state)
        listener = state['listener']
        wait(lambda: listener.first_at, args.timeout,
             'no ctrlz supervisor published on /diagnostics')
        seen, started, refreshed = 0, time.monotonic(), time.monotonic()
        with ctrl_c_sets() as stop:
            while not stop.is_set() and (args.duration <= 0
                                         or time.monotonic() - started < args.duration):
                if time.monotonic() - refreshed > 2.0:
                    for source in REFRESHED:
                        source(session, feed, state)
                    refreshed = time.monotonic()
                new, seen = feed.drain(seen)
                _show(feed, listener, new, live)
                stop.wait(0.25 if not live else 0.5)
            _show(feed, listener, feed.drain(seen, force=True)[0], live)
    return 0


def _show(feed, listener, new, live) -> None:
    if live:
        statuses = listener.snapshot().values()
        sys.stdout.write('\x1b[H\x1b[2J' + render(statuses) + '\n\n'
                         + '\n'.join(feed.events[-20:]) + '\n')
    else:
        for line in new:
            print(line)
    sys.stdout.flush()


def add_parser(sub):
    p = sub.add_parser('watch', help='live view with decisions as they happen',
                       description='Show the supervised trainers and, as they happen, '
                       'evaluations, decisions (keep or revert), reverts and failures. Ctrl-C '
                       'ends it.')
    p.add_argument('namespaces', nargs='*', metavar='NS',
                   help='trainer namespaces whose evaluations to show (default: all found)')
    p.add_argument('--plain', action='store_true',
                   help='print event lines only, no full-screen view (default when not a tty)')
    p.add_argument('--duration', type=float, default=0.0,
                   help='stop after this many seconds (default: until Ctrl-C)')
    p.add_argument('--timeout', type=float, default=10.0,
                   help='seconds to wait for a supervisor (default 10)')
    p.set_defaults(run=run)
