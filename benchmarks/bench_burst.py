"""Bursts and floods against the real nodes over loopback DDS (issue 8, item 5).

1. Burst: 2,000 evaluations published as fast as possible to a supervisor with a store;
   every one must end up processed or counted in ``missed_evaluations``.
2. Sustained: evaluations at a fixed rate (default 2,500/s) for a few seconds, with a store:
   the supervisor must keep up (processed rate >= 2,000/s). The publisher sleeps between
   evaluations (a busy-wait would take one of the supervisor's cores); besides the rate, the
   supervisor process's CPU time per evaluation (from /proc: all threads, and the executor's
   thread alone) is printed, the steadier figure on shared cores. ``--profile`` runs the
   supervisor under cProfile on its main thread's CPU clock and prints where the time went.
3. Revert flood: 1,000 concurrent revert requests (from 20 clients) to a real trainer while
   it trains; every one answered, the trainer's steps/s during the flood, and a valid
   request sent during the flood answered.

Prints figures; it is not a test. Run (domain 10..139, never the experiment grid's)::

    ROS_DOMAIN_ID=77 bash scripts/with_env.sh .venv/bin/python -m benchmarks.bench_burst \
        --domain 77

The nodes are started by :mod:`experiments.launch` (``node_argv``, ``NodeProcess``), as the
runner and the tests start them. The trainer's steps/s come from its episodes.csv
(:class:`experiments.episodes.StepMeter`), never from its log text.
"""

import argparse
import os
from pathlib import Path
import pstats
import sys
import tempfile
import threading
import time

os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'

from ctrlz_msgs_py import names  # noqa: E402
from ctrlz_msgs_py.convert import evaluation_to_msg, revert_request_to_srv  # noqa: E402
from ctrlz_msgs_py.diagnostics import status_from_msg  # noqa: E402
from ctrlz_msgs_py.polling import poll  # noqa: E402
from ctrlz_msgs_py.qos import DIAGNOSTICS_QOS, EVALUATION_QOS, REVERT_SERVICE_QOS  # noqa: E402
from ctrlz_msgs_py.records import ContractError, Evaluation, RevertRequest  # noqa: E402
from diagnostic_msgs.msg import DiagnosticArray  # noqa: E402
from experiments.episodes import StepMeter  # noqa: E402
from experiments.launch import node_argv, NodeProcess  # noqa: E402
import rclpy  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from rcl_interfaces.srv import SetParametersAtomically  # noqa: E402
from std_msgs.msg import Float64MultiArray  # noqa: E402


def cpu_seconds(pid: int, thread=None) -> float:
    """:return: The CPU time (user + system) a process (or one of its threads) has used."""
    path = f'/proc/{pid}/stat' if thread is None else f'/proc/{pid}/task/{thread}/stat'
    fields = Path(path).read_text().rsplit(')', 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf('SC_CLK_TCK')


#: Runs a node script under cProfile timed by the main thread's CPU clock (not wall time:
#: the executor's waits and the other processes on the shared cores do not count), and writes
#: the stats when it exits (on SIGINT).
_PROFILED = """
import cProfile, runpy, sys, time
out, sys.argv = sys.argv[1], sys.argv[2:]
profiler = cProfile.Profile(time.thread_time)
profiler.enable()
try:
    runpy.run_path(sys.argv[0], run_name='__main__')
except SystemExit:
    pass
finally:
    profiler.disable()
    profiler.dump_stats(out)
"""


def start(package, name, ros_args, domain, log, profile=None):
    """Start a node as ``ros2 run`` does (:mod:`experiments.launch`); with ``profile`` (a
    path), under cProfile (:data:`_PROFILED`), which writes its stats there."""
    argv = node_argv(package, name, *ros_args)
    if profile is not None:
        argv = [sys.executable, '-c', _PROFILED, str(profile), *argv]
    return NodeProcess(argv, domain, log)


class Spinner:
    def __init__(self, domain):
        self.context = rclpy.Context()
        rclpy.init(context=self.context, domain_id=domain)
        self.node = rclpy.create_node('bench_burst', context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self._stop = threading.Event()
        self.status = {}
        self.node.create_subscription(DiagnosticArray, names.DIAGNOSTICS_TOPIC, self._diag,
                                      DIAGNOSTICS_QOS)
        self.thread = threading.Thread(target=self._spin, daemon=True)
        self.thread.start()

    def _diag(self, msg):
        for status in msg.status:
            try:
                record = status_from_msg(status)
            except ContractError:
                continue
            self.status[record.namespace] = record

    def _spin(self):
        while not self._stop.is_set():
            self.executor.spin_once(timeout_sec=0.02)

    def close(self):
        self._stop.set()
        self.thread.join(5)
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.context)


def wait(predicate, timeout) -> bool:
    return bool(poll(predicate, timeout, 0.02))


def supervisor_phase(spin, domain, ns, count, rate, work, history=(), profile=None,
                     log_level='warn'):
    store = tempfile.mkdtemp(prefix='ctrlz-bench-store-', dir=work)
    extra = [x for p in history for x in ('-p', p)]
    sup = start('ctrlz_ros', 'supervisor',
                ['-p', f'trainers:=["{ns}"]', '-p', f'store_dir:={store}',
                 '-p', 'diagnostics_period_s:=0.2', '-p', 'threshold:=0.0', *extra,
                 '--log-level', log_level], domain,
                Path(work) / f'supervisor{ns.replace("/", "-")}.log', profile)
    pub = spin.node.create_publisher(Float64MultiArray, names.evaluation_topic(ns),
                                     EVALUATION_QOS)
    try:
        assert wait(lambda: pub.get_subscription_count() > 0, 30), 'supervisor not subscribed'
        msgs = [evaluation_to_msg(Evaluation(i, tuple(float(i + j) for j in range(20)),
                                             run_id='bench')) for i in range(count)]
        cpu, main = cpu_seconds(sup.proc.pid), cpu_seconds(sup.proc.pid, sup.proc.pid)
        begin = time.perf_counter()
        for i, msg in enumerate(msgs):
            if rate:
                # Paced by sleeping, not spinning: a busy-wait publisher would take a core
                # from the supervisor it measures (this machine has two). Evaluations due
                # within the sleep's granularity go out together; the rate stays ``rate``.
                ahead = begin + i / rate - time.perf_counter()
                if ahead > 0.001:
                    time.sleep(ahead)
            pub.publish(msg)
        published_s = time.perf_counter() - begin

        def settled():
            s = spin.status.get(ns)
            extra = dict(s.extra) if s else {}
            return s is not None and s.evaluations + int(extra.get('missed_evaluations', 0)) \
                >= count - 1 and extra.get('pending_writes') == '0'
        done = wait(settled, 120)
        cpu = cpu_seconds(sup.proc.pid) - cpu
        main = cpu_seconds(sup.proc.pid, sup.proc.pid) - main  # the executor's thread
        s = spin.status.get(ns)
        # Diagnostics come every 0.2 s: the processing time is bounded by this.
        elapsed = time.perf_counter() - begin
        extra = dict(s.extra) if s else {}
        missed = int(extra.get('missed_evaluations', 0))
        evaluations = s.evaluations if s else 0
        tail = 0 if s is None or s.last_checkpoint is None else count - 1 - s.last_checkpoint
        return dict(published=count, published_s=published_s, processed=evaluations,
                    missed=missed, tail_missed=tail, settled=done, elapsed_s=elapsed,
                    dropped=s.dropped_messages if s else None,
                    cpu_us=cpu / max(evaluations, 1) * 1e6,
                    main_us=main / max(evaluations, 1) * 1e6)
    finally:
        spin.node.destroy_publisher(pub)
        sup.stop()


def flood_phase(spin, domain, work, requests, clients):
    ns = '/flood'
    log = Path(work) / 'trainer.log'
    out = Path(work) / 'flood-trainer'
    trainer = start('agent_node', 'trainer',
                    ['-r', f'__ns:={ns}', '-p', 'env:=InvertedPendulum-v5',
                     '-p', 'algo:=reinforce', '-p', 'total_steps:=100000000',
                     '-p', 'train_episodes:=5', '-p', 'eval_episodes:=2',
                     '-p', 'progress_period_s:=1.0', '-p', f'output_dir:={out}'], domain, log)
    # The trainer's steps/s from its episodes.csv (no log text), polled in a thread.
    meter = StepMeter(out / 'episodes.csv')
    polling = threading.Event()

    def poll():
        while not polling.is_set():
            meter.poll()
            time.sleep(0.05)
    poller = threading.Thread(target=poll, daemon=True)
    poller.start()
    try:
        # Deep response queues, so the bench counts every answer the trainer sends.
        calls = [spin.node.create_client(SetParametersAtomically, names.revert_service(ns),
                                         qos_profile=REVERT_SERVICE_QOS)
                 for _ in range(clients)]
        assert wait(lambda: all(c.service_is_ready() for c in calls), 60), 'no revert service'

        assert wait(lambda: len(meter.samples) >= 2 and meter.samples[-1][0]
                    - meter.samples[0][0] >= 4.0, 60), 'no episodes'
        before = meter.rate(start=time.monotonic() - 3.0)
        answered = [0]
        lock = threading.Lock()

        def done(_):
            with lock:
                answered[0] += 1
        mark = time.monotonic()
        begin = time.perf_counter()
        futures = []
        for i in range(requests):
            request = revert_request_to_srv(RevertRequest(10 ** 6 + i, reason='flood'))
            future = calls[i % clients].call_async(request)
            future.add_done_callback(done)
            futures.append(future)
        # The supervisor's request, sent in the middle of the flood: checkpoint 0 is known.
        valid = calls[0].call_async(revert_request_to_srv(RevertRequest(0, trigger_id=1)))
        ok = wait(lambda: answered[0] >= requests and valid.done(), 60)
        flood_s = time.perf_counter() - begin
        time.sleep(2.5)
        during = meter.rate(start=mark)
        result = valid.result().result if valid.done() else None
        return dict(requests=requests, answered=answered[0], all_answered=ok,
                    flood_s=flood_s, steps_before=before, steps_during=during,
                    valid_answer=None if result is None else (result.successful, result.reason))
    finally:
        polling.set()
        poller.join(5)
        trainer.stop()


def report_profile(path, label, lines=30):
    """Print the supervisor's main-thread profile: by own time, then by cumulative time."""
    if not Path(path).exists():
        print(f'profile ({label}): none written ({path})')
        return
    stats = pstats.Stats(str(path), stream=sys.stdout)
    stats.strip_dirs()
    print(f'profile ({label}), by own time:')
    stats.sort_stats('tottime').print_stats(lines)
    print(f'profile ({label}), by cumulative time:')
    stats.sort_stats('cumulative').print_stats(lines)


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--domain', type=int, default=int(os.environ.get('ROS_DOMAIN_ID', 77)))
    parser.add_argument('--burst', type=int, default=2000)
    parser.add_argument('--rate', type=float, default=2500.0)
    parser.add_argument('--seconds', type=float, default=4.0)
    parser.add_argument('--requests', type=int, default=1000)
    parser.add_argument('--clients', type=int, default=20)
    parser.add_argument('--skip-flood', action='store_true')
    parser.add_argument('--skip-burst', action='store_true')
    parser.add_argument('--history', choices=('all', 'best_k', 'both'), default='both',
                        help='which sustained phases to run')
    parser.add_argument('--log-level', default='warn', choices=('debug', 'info', 'warn'),
                        help="the supervisor's log level (its default is info: a line per "
                             'evaluation, within its budget)')
    parser.add_argument('--profile', action='store_true',
                        help='run each sustained supervisor under cProfile (main-thread CPU '
                             'time) and print where it went')
    args = parser.parse_args()
    if not 10 <= args.domain <= 139:
        parser.error('use a domain in 10..139 (140..229 belong to the experiment grid)')
    work = tempfile.mkdtemp(prefix='ctrlz-bench-burst-')
    spin = Spinner(args.domain)
    try:
        burst = None if args.skip_burst else supervisor_phase(
            spin, args.domain, '/burst', args.burst, 0.0, work, log_level=args.log_level)
        print(f'burst: {burst["published"]} evaluations published in '
              f'{burst["published_s"] * 1e3:.0f} ms; processed {burst["processed"]}, counted '
              f'missed {burst["missed"]} (+{burst["tail_missed"]} lost at the tail), dropped '
              f'{burst["dropped"]}; settled in {burst["elapsed_s"]:.2f} s (diagnostics every '
              f'0.2 s) -> {burst["processed"] / burst["elapsed_s"]:.0f} evaluations/s; '
              f'{burst["cpu_us"]:.0f} us of supervisor CPU per evaluation') \
            if burst is not None else None
        count = int(args.rate * args.seconds)
        # history=all: the test runs against every earlier checkpoint, so its cost grows with
        # the history; best_k (k=10) keeps it constant and measures the ingest and store path.
        phases = (('all', 'history=all', ()),
                  ('best_k', 'history=best_k k=10', ('history:=best_k', 'k:=10')))
        for mode, label, history in phases:
            if args.history not in (mode, 'both'):
                continue
            ns = '/sustained_' + mode
            profile = Path(work) / f'supervisor-{mode}.prof' if args.profile else None
            sustained = supervisor_phase(spin, args.domain, ns, count, args.rate, work,
                                         history, profile, args.log_level)
            print(f'sustained ({label}): {count} evaluations at {args.rate:.0f}/s (published in '
                  f'{sustained["published_s"]:.2f} s); processed {sustained["processed"]}, '
                  f'missed {sustained["missed"]}; all processed and durable after '
                  f'{sustained["elapsed_s"]:.2f} s -> '
                  f'{sustained["processed"] / sustained["elapsed_s"]:.0f} evaluations/s with a '
                  f'store; the supervisor process used {sustained["cpu_us"]:.0f} us of CPU per '
                  f'evaluation ({sustained["main_us"]:.0f} us in the executor thread, the rest '
                  'in DDS and the writer)')
            if profile is not None:
                report_profile(profile, label)
        if not args.skip_flood:
            flood = flood_phase(spin, args.domain, work, args.requests, args.clients)
            print(f'revert flood: {flood["answered"]}/{flood["requests"]} concurrent requests '
                  f'answered in {flood["flood_s"]:.2f} s; valid request answered: '
                  f'{flood["valid_answer"]}; trainer steps/s before {flood["steps_before"]:.0f}, '
                  f'during/after {flood["steps_during"]:.0f} (from its episodes.csv)')
    finally:
        spin.close()
    print(f'logs in {work}')


if __name__ == '__main__':
    main()
