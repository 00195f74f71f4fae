"""Where the supervisor's time per evaluation goes: the real node, in this process.

Builds a real :class:`~ctrlz_ros.supervisor_node.SupervisorNode` (rclpy, a store in a temporary
directory, its writer thread) and feeds it ``--count`` evaluations through the same callback
the subscription calls, each first deserialized from its CDR bytes as rclpy's take does. It
prints the time per evaluation of each stage of the path (deserialize; the whole callback:
conversion, decision, history, store queue, decision record and its publish), measured
without a profiler, and with ``--profile`` the callback's split by function (cProfile, which
inflates small calls: read it as a split, not as absolute times). The writer thread's fsyncs
run beside it, as in the node. ``bench_burst`` measures the same path over DDS.

Run (domain 10..139)::

    ROS_DOMAIN_ID=22 bash scripts/with_env.sh .venv/bin/python -m benchmarks.bench_ingest \
        --domain 22
"""

import argparse
import cProfile
import functools
import importlib
import os
import pstats
import sys
import tempfile
import time

os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'

from ctrlz_msgs_py.convert import evaluation_to_msg  # noqa: E402
from ctrlz_msgs_py.records import Evaluation  # noqa: E402
from ctrlz_ros.supervisor_node import SupervisorNode  # noqa: E402
import rclpy  # noqa: E402
from rclpy.logging import LoggingSeverity  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from rclpy.serialization import deserialize_message, serialize_message  # noqa: E402
from std_msgs.msg import Float64MultiArray  # noqa: E402


#: The stages timed (module, attribute, label, depth): each wrapped in a pair of calls to the
#: thread's CPU clock (~1 us; CPU, not wall time, so that other processes on the shared cores
#: do not count), far lighter than cProfile; the inner ones are parts of the outer one above.
STAGES = (
    ('ctrlz_ros.supervisor_node', 'evaluation_from_msg', 'convert (evaluation_from_msg)', 0),
    ('ctrlz_ros.core.supervision', 'Supervision.on_evaluation', 'Supervision.on_evaluation', 0),
    ('ctrlz_ros.core.supervision', 'decide', 'decide', 1),
    ('ctrlz_ros.core.supervision', 'encode_document', 'encode the record (json)', 1),
    ('ctrlz_ros.core.history', 'History.add', 'History.add', 1),
    ('ctrlz_ros.core.supervision', 'Supervision._journal', 'journal line (state json, queue)', 1),
    # The row is queued inside on_evaluation, before the journal line (a plan's barrier).
    ('ctrlz_ros.supervisor_node', 'SupervisorNode._record_decision', 'decision record', 1),
    ('ctrlz_ros.core.decision_log', 'DecisionLog.append', 'decisions.csv row (queue)', 2),
    ('ctrlz_ros.supervisor_node', 'SupervisorNode._publish_decision', 'decision message', 0),
    ('ctrlz_ros.supervisor_node', 'decision_to_msg', 'decision_to_msg', 1),
)


class Split:
    """Wrap each stage in a timer; :meth:`report` prints us per evaluation."""

    def __init__(self):
        self.totals = {}
        self._undo = []
        for module_name, attribute, label, _ in STAGES:
            module = importlib.import_module(module_name)
            owner, name = module, attribute
            if '.' in attribute:
                cls, name = attribute.split('.')
                owner = getattr(module, cls)
            original = getattr(owner, name)
            self.totals[label] = 0.0
            setattr(owner, name, self._timed(original, label))
            self._undo.append((owner, name, original))

    def _timed(self, function, label):
        totals, clock = self.totals, time.thread_time

        @functools.wraps(function)
        def timed(*args, **kwargs):
            began = clock()
            try:
                return function(*args, **kwargs)
            finally:
                totals[label] += clock() - began
        return timed

    def undo(self):
        for owner, name, original in reversed(self._undo):
            setattr(owner, name, original)

    def report(self, n, callback_s):
        """:param callback_s: The callback thread's CPU time over the ``n`` evaluations."""
        outer = 0.0
        for _, _, label, depth in STAGES:
            if depth == 0:
                outer += self.totals[label]
            print(f'  {"  " * depth}{label:<40} {self.totals[label] / n * 1e6:8.1f} us')
        print(f'  {"rest of the callback (logging, guards)":<40} '
              f'{(callback_s - outer) / n * 1e6:8.1f} us')
        print('  (CPU time of the callback thread, per evaluation)')


def make_node(context, ns, store, history):
    overrides = [Parameter('trainers', value=[ns]), Parameter('store_dir', value=store),
                 Parameter('threshold', value=0.0), Parameter('history', value=history)]
    if history == 'best_k':
        overrides.append(Parameter('k', value=10))
    return SupervisorNode(context=context, parameter_overrides=overrides)


def run(args, history, profile):
    ns = '/ingest'
    context = rclpy.Context()
    rclpy.init(context=context, domain_id=args.domain)
    node = make_node(context, ns, tempfile.mkdtemp(prefix='ctrlz-bench-ingest-'), history)
    if args.log_level:
        node.get_logger().set_level(getattr(LoggingSeverity, args.log_level.upper()))
    split = Split() if args.split and not profile else None
    try:
        wire = [serialize_message(evaluation_to_msg(Evaluation(
            i, tuple(float(i + j) for j in range(args.returns)), run_id='bench')))
            for i in range(args.count)]
        began = time.perf_counter()
        msgs = [deserialize_message(b, Float64MultiArray) for b in wire]
        deserialize_s = time.perf_counter() - began
        profiler = cProfile.Profile() if profile else None
        callback = node._evaluation_callback(ns)
        began, cpu, main = time.perf_counter(), time.process_time(), time.thread_time()
        if profiler is not None:
            profiler.enable()
        for msg in msgs:
            callback(msg)
        if profiler is not None:
            profiler.disable()
        callback_s = time.perf_counter() - began
        main_s = time.thread_time() - main
        node._writer.flush()
        durable_s = time.perf_counter() - began
        cpu_s = time.process_time() - cpu
        status = node._trainers[ns].current
        assert status.evaluations == args.count, (status.evaluations, status.last_problem)
        n = args.count
        print(f'{history}: {n} evaluations of {args.returns} returns: deserialize '
              f'{deserialize_s / n * 1e6:.1f} us, callback {callback_s / n * 1e6:.1f} us '
              f'per evaluation ({n / callback_s:.0f}/s); all durable after {durable_s:.2f} s '
              f'({node._writer.batches} writer batches); process CPU {cpu_s / n * 1e6:.1f} us '
              f'per evaluation (both threads), {main_s / n * 1e6:.1f} us in the callback thread'
              + (' [under cProfile]' if profile else ''))
        if split is not None:
            split.report(n, main_s)
        if profiler is not None:
            stats = pstats.Stats(profiler, stream=sys.stdout)
            stats.strip_dirs().sort_stats('cumulative').print_stats(args.lines)
            stats.sort_stats('tottime').print_stats(args.lines)
    finally:
        if split is not None:
            split.undo()
        node.destroy_node()
        rclpy.try_shutdown(context=context)


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--domain', type=int, default=int(os.environ.get('ROS_DOMAIN_ID', 22)))
    parser.add_argument('--count', type=int, default=10000)
    parser.add_argument('--returns', type=int, default=20)
    parser.add_argument('--history', choices=('all', 'best_k', 'both'), default='both')
    parser.add_argument('--profile', action='store_true')
    parser.add_argument('--lines', type=int, default=35)
    parser.add_argument('--no-split', dest='split', action='store_false',
                        help='do not time the stages (a perf_counter pair around each)')
    parser.add_argument('--log-level', choices=('debug', 'info', 'warn', 'error'),
                        help="the node's log level (default: the node's own, info)")
    args = parser.parse_args()
    if not 10 <= args.domain <= 139:
        parser.error('use a domain in 10..139 (140..229 belong to the experiment grid)')
    for history in ('all', 'best_k'):
        if args.history in (history, 'both'):
            run(args, history, False)
            if args.profile:
                run(args, history, True)


if __name__ == '__main__':
    main()
