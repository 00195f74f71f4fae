#!/usr/bin/env python3
"""One supervisor against N stand-in trainers over loopback DDS: reverts, latency, load.

One real supervisor process watches N trainer namespaces; stand-in trainers (``--hosts``
processes, each hosting N / hosts namespaces on one node) speak the contract: evaluation
topic and revert service per namespace. Three phases:

1. fill: every trainer publishes 30 improving evaluations (M=20 returns) at once; the time
   until the supervisor has processed all of them gives the evaluations/s it sustains;
2. steady: every trainer evaluates every ``--period`` seconds, staggered evenly, so that the
   supervisor sees N / period evaluations/s; one improving evaluation each, then
3. collapse: each trainer's next evaluation collapses; the stand-in records when its revert
   service receives the request (same process, same clock as the publish).

Prints reverts correct / expected (one request per trainer, to its best checkpoint, for the
collapse), the collapse-published -> revert-request-received latency (p50 / p99 / max), the
evaluations/s, the supervisor's RSS and CPU in each phase, and where a revert's time goes
(from the supervisor's log lines; with ``--log-level info`` also until the response is
handled). Not a test.

Run (domain 10..139, never the experiment grid's)::

    bash scripts/with_env.sh .venv/bin/python -m benchmarks.bench_scale --trainers 100
"""

import argparse
import json
import os
from pathlib import Path
import re
import subprocess
import sys
import tempfile
import time

from ctrlz_msgs_py import names
from ctrlz_msgs_py.convert import evaluation_to_msg, revert_request_from_srv, revert_result_to_srv
from ctrlz_msgs_py.qos import EVALUATION_QOS
from ctrlz_msgs_py.records import ContractError, Evaluation, RevertResult
from ctrlz_msgs_py.testing import DiagnosticsListener, SpunContext
from ctrlz_ros.core.heap import freeze_survivors
import numpy as np
from rcl_interfaces.srv import SetParametersAtomically
from std_msgs.msg import Float64MultiArray

from experiments.domains import DomainPool
from experiments.launch import node_argv, node_env, NodeProcess

FILL = 30  # improving evaluations per trainer before the steady phase
RETURNS = 20  # returns per evaluation (M)


def improving(checkpoint_id: int):
    """Returns that beat every earlier evaluation outright (rho = 1: no revert)."""
    return tuple(10.0 * checkpoint_id + 0.1 * k for k in range(RETURNS))


def collapse():
    return tuple(-1000.0 + 0.1 * k for k in range(RETURNS))


# -- a process hosting stand-in trainers ---------------------------------------------------

class StandIn:
    """One trainer namespace: an evaluation publisher and a revert service that records."""

    def __init__(self, node, ns: str):
        self.ns = ns
        self.publisher = node.create_publisher(Float64MultiArray, names.evaluation_topic(ns),
                                               EVALUATION_QOS)
        self.calls = []
        self.collapse_at = None
        node.create_service(SetParametersAtomically, names.revert_service(ns), self._on_revert)

    def _on_revert(self, request, response):
        received = time.time()
        try:
            record = revert_request_from_srv(request, namespace=self.ns)
        except ContractError as exc:
            return revert_result_to_srv(RevertResult(False, str(exc)), response)
        self.calls.append((received, record.checkpoint_id, record.trigger_id))
        return revert_result_to_srv(RevertResult(True, 'scheduled'), response)

    def evaluate(self, checkpoint_id: int, returns):
        self.publisher.publish(evaluation_to_msg(Evaluation(checkpoint_id, returns,
                                                            run_id='scale')))


def wait_for(path: Path, timeout: float):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        try:
            return json.loads(path.read_text())
        except (OSError, ValueError):
            time.sleep(0.05)
    raise SystemExit(f'{path} did not appear within {timeout:.0f} s')


def sleep_until(wall: float):
    while True:
        left = wall - time.time()
        if left <= 0:
            return
        time.sleep(min(left, 0.05) if left > 0.002 else 0.0002)


def host(args):
    work = Path(args.work)
    namespaces = args.namespaces.split(',')
    # The events executor, as the supervisor's: the stand-ins' own wake-ups stay out of the
    # measured latency.
    ros = SpunContext(args.domain, events=True)
    node = ros.node(f'scale_host_{args.host}')
    trainers = [StandIn(node, ns) for ns in namespaces]
    try:
        deadline = time.monotonic() + args.discovery_timeout
        while any(t.publisher.get_subscription_count() == 0 for t in trainers):
            if time.monotonic() > deadline:
                raise SystemExit(f'host {args.host}: the supervisor did not subscribe')
            time.sleep(0.1)
        # The stand-ins' own full collections (76 ms seen) would land in the measured
        # latency: their survivors leave the collector's reach, as the supervisor's do.
        if args.freeze_heap:
            freeze_survivors()
        (work / f'ready{args.host}').write_text('{}')
        control = wait_for(work / 'fill.json', 3600)
        sleep_until(control['at'])
        for trainer in trainers:
            for checkpoint_id in range(FILL):
                trainer.evaluate(checkpoint_id, improving(checkpoint_id))
        if args.freeze_heap:
            freeze_survivors()
        control = wait_for(work / 'steady.json', 3600)
        # Trainer i evaluates at its offset in each period: N / period evaluations/s.
        schedule = []
        for index, trainer in enumerate(trainers):
            offset = control['at'] + args.period * (args.host + index * args.hosts) / args.total
            schedule.append((offset, trainer, FILL, improving(FILL)))
            schedule.append((offset + args.period, trainer, FILL + 1, collapse()))
        schedule.sort(key=lambda item: item[0])
        for at, trainer, checkpoint_id, returns in schedule:
            sleep_until(at)
            if checkpoint_id == FILL + 1:
                trainer.collapse_at = time.time()
            trainer.evaluate(checkpoint_id, returns)
        end = time.monotonic() + args.answer_timeout
        while time.monotonic() < end and any(not t.calls for t in trainers):
            time.sleep(0.05)
        time.sleep(1.0)  # duplicates, if any, arrive too
        results = {t.ns: {'collapse_at': t.collapse_at, 'calls': t.calls} for t in trainers}
        (work / f'host{args.host}.json').write_text(json.dumps(results))
    finally:
        ros.close()


# -- the orchestrator ------------------------------------------------------------------------

def evaluations(diagnostics) -> int:
    """:return: The evaluations the supervisor reports having processed, over all trainers."""
    return sum(s.evaluations for s in diagnostics.snapshot().values())


def process_usage(pid: int):
    """:return: (cpu seconds, RSS MB) of a process, from /proc."""
    fields = Path(f'/proc/{pid}/stat').read_text().rsplit(')', 1)[1].split()
    cpu = (int(fields[11]) + int(fields[12])) / os.sysconf('SC_CLK_TCK')
    rss = 0.0
    for line in Path(f'/proc/{pid}/status').read_text().splitlines():
        if line.startswith('VmRSS:'):
            rss = int(line.split()[1]) / 1024
    return cpu, rss


# Long on purpose: the benchmark's phases (start, fill, collapse, measure, stop) in order.
def orchestrate(args):
    work = Path(tempfile.mkdtemp(prefix='ctrlz-bench-scale-'))
    namespaces = [f'/t{i:04d}' for i in range(args.trainers)]
    params = ['-p', 'trainers:=[' + ', '.join(f'"{ns}"' for ns in namespaces) + ']',
              '-p', f'diagnostics_period_s:={args.diagnostics_period}',
              '-p', f'freeze_heap:={str(args.freeze_heap).lower()}']
    if args.store:
        params += ['-p', f'store_dir:={work / "store"}']
    supervisor = NodeProcess(node_argv('ctrlz_ros', 'supervisor', *params, '--log-level',
                                       args.log_level),
                             args.domain, work / 'supervisor.log')
    hosts = []
    env = node_env(args.domain)
    for h in range(args.hosts):
        mine = namespaces[h::args.hosts]
        hosts.append(subprocess.Popen(
            [sys.executable, '-m', 'benchmarks.bench_scale', '--as-host', str(h),
             '--hosts', str(args.hosts), '--total', str(args.trainers),
             '--namespaces', ','.join(mine), '--work', str(work), '--domain', str(args.domain),
             '--period', str(args.period), '--answer-timeout', str(args.answer_timeout),
             '--discovery-timeout', str(args.discovery_timeout)]
            + ([] if args.freeze_heap else ['--no-freeze-heap']),
            env=env, stdout=open(work / f'host{h}.log', 'wb'), stderr=subprocess.STDOUT,
            start_new_session=True))
    ros = SpunContext(args.domain, events=True)
    diagnostics = DiagnosticsListener(ros.node('scale_bench'))
    try:
        started = time.monotonic()
        for h in range(args.hosts):
            while not (work / f'ready{h}').exists():
                if not supervisor.alive():
                    raise SystemExit('the supervisor exited:\n' + supervisor.output()[-2000:])
                time.sleep(0.1)
        # Service discovery runs beside topic discovery; give the supervisor's clients time.
        time.sleep(args.settle)
        discovered_s = time.monotonic() - started
        print(f'{args.trainers} trainers on {args.hosts} host process(es); discovery '
              f'{discovered_s:.1f} s (incl. {args.settle:.0f} s settle); store: '
              f'{"yes" if args.store else "no"}; supervisor log level {args.log_level}; '
              f'freeze_heap {str(args.freeze_heap).lower()}; /diagnostics every '
              f'{args.diagnostics_period:g} s; '
              f'load average {" ".join(f"{x:.2f}" for x in os.getloadavg())}', flush=True)
        expected = args.trainers * FILL
        cpu0, rss0 = process_usage(supervisor.proc.pid)
        at = time.time() + 1.0
        (work / 'fill.json').write_text(json.dumps({'at': at}))
        deadline = time.monotonic() + args.fill_timeout
        while evaluations(diagnostics) < expected and time.monotonic() < deadline:
            if not supervisor.alive():
                raise SystemExit('the supervisor exited:\n' + supervisor.output()[-2000:])
            time.sleep(0.05)
        # Diagnostics come every --diagnostics-period s: the processing time is at most that
        # much shorter.
        fill_s = time.time() - at
        cpu1, rss1 = process_usage(supervisor.proc.pid)
        processed = evaluations(diagnostics)
        # Parsing 2,000 statuses/s (1,000 trainers) took a share of the 2 cores the measured
        # phase needs; it is not measured there.
        diagnostics.close()
        print(f'fill: {processed}/{expected} evaluations processed in {fill_s:.2f} s -> '
              f'{processed / fill_s:.0f} evaluations/s sustained; supervisor CPU '
              f'{(cpu1 - cpu0) / fill_s * 100:.0f}% of a core, RSS {rss0:.0f} -> {rss1:.0f} MB',
              flush=True)
        at = time.time() + 2.0
        (work / 'steady.json').write_text(json.dumps({'at': at}))
        results = {}
        for h in range(args.hosts):
            results.update(wait_for(work / f'host{h}.json',
                                    2 * args.period + args.answer_timeout + 60))
        steady_s = time.time() - at
        cpu2, rss2 = process_usage(supervisor.proc.pid)
        report(args, results, steady_s, cpu2 - cpu1, rss2)
        breakdown(results, work / 'supervisor.log')
    finally:
        ros.close()
        for proc in hosts:
            try:
                proc.wait(10)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait(5)
        supervisor.stop()
    print(f'logs in {work}')


def report(args, results, steady_s, cpu_s, rss):
    latencies, correct, duplicates = [], 0, 0
    for ns, result in sorted(results.items()):
        calls = result['calls']
        duplicates += max(0, len(calls) - 1)
        if calls and calls[0][1] == FILL and calls[0][2] == FILL + 1:
            correct += 1
        if calls and result['collapse_at'] is not None:
            latencies.append((calls[0][0] - result['collapse_at']) * 1e3)
    rate = args.trainers / args.period
    print(f'steady + collapse: {args.trainers} trainers each evaluating every '
          f'{args.period:g} s ({rate:.1f} evaluations/s offered) over {steady_s:.1f} s; '
          f'supervisor CPU {cpu_s / steady_s * 100:.1f}% of a core, RSS {rss:.0f} MB')
    print(f'reverts correct {correct}/{args.trainers} (duplicates {duplicates})')
    if latencies:
        values = np.array(latencies)
        print(f'collapse published -> revert request received ({values.size}): p50 '
              f'{np.percentile(values, 50):.1f} ms, p99 {np.percentile(values, 99):.1f} ms, '
              f'max {values.max():.1f} ms')


_LINE = re.compile(r'\[(\w+)\] \[([\d.]+)\] \[ctrlz_supervisor\]: (/t\d+): (.*)')


def breakdown(results, log: Path):
    """
    Where a revert's time goes, from the supervisor's warning lines (their wall-clock stamps,
    the same clock as the stand-ins'): the decision's line is written just after the request
    is sent, the "accepted" line when the response is handled.
    """
    decided, answered, failed = {}, {}, 0
    for line in log.read_text(errors='replace').splitlines():
        match = _LINE.match(line)
        if match is None:
            continue
        stamp, ns, text = float(match.group(2)), match.group(3), match.group(4)
        if '-> revert to checkpoint' in text:
            decided.setdefault(ns, stamp)
        elif 'accepted the revert' in text:
            answered.setdefault(ns, stamp)
        elif 'failed (' in text:
            failed += 1
    parts = {'collapse published -> decided (request sent)': [],
             'decided -> request received': [], 'decided -> response handled': []}
    for ns, result in results.items():
        if ns not in decided or result['collapse_at'] is None:
            continue
        parts['collapse published -> decided (request sent)'].append(
            decided[ns] - result['collapse_at'])
        if result['calls']:
            parts['decided -> request received'].append(result['calls'][0][0] - decided[ns])
        if ns in answered:
            parts['decided -> response handled'].append(answered[ns] - decided[ns])
    print(f'where the time goes ({len(decided)} decided, {len(answered)} answered, {failed} '
          'failed attempts):')
    for name, values in parts.items():
        if values:
            values = np.array(values) * 1e3
            print(f'  {name}: p50 {np.percentile(values, 50):.1f} ms, p99 '
                  f'{np.percentile(values, 99):.1f} ms, max {values.max():.1f} ms')


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--trainers', type=int, default=100)
    parser.add_argument('--hosts', type=int, default=2, help='stand-in host processes')
    parser.add_argument('--period', type=float, default=None,
                        help='seconds between one trainer\'s evaluations (default: trainers / 50'
                        ', so 20 s for 1,000)')
    parser.add_argument('--store', action='store_true', help='give the supervisor a store_dir')
    parser.add_argument('--log-level', default='warn')
    parser.add_argument('--diagnostics-period', type=float, default=0.5,
                        help="the supervisor's diagnostics_period_s (its default is 1.0; 0.5 "
                        'here since the first figures, for a finer fill time)')
    parser.add_argument('--no-freeze-heap', dest='freeze_heap', action='store_false',
                        help="CPython's collector in the supervisor (freeze_heap:=false) and the "
                        'stand-ins, for the side-by-side comparison')
    parser.add_argument('--settle', type=float, default=5.0)
    parser.add_argument('--fill-timeout', type=float, default=300.0)
    parser.add_argument('--answer-timeout', type=float, default=15.0)
    parser.add_argument('--discovery-timeout', type=float, default=300.0)
    parser.add_argument('--domain', type=int, default=None,
                        help='default: a free one of the flock\'d pool (10..139)')
    # the host processes' own arguments
    parser.add_argument('--as-host', type=int, default=None, help=argparse.SUPPRESS)
    parser.add_argument('--total', type=int, default=0, help=argparse.SUPPRESS)
    parser.add_argument('--namespaces', default='', help=argparse.SUPPRESS)
    parser.add_argument('--work', default='', help=argparse.SUPPRESS)
    args = parser.parse_args()
    pool = None
    if args.domain is None:
        pool = DomainPool(10, 139)
        args.domain = pool.acquire()
    if not 10 <= args.domain <= 139:
        parser.error('use a domain in 10..139 (140..229 belong to the experiment grid)')
    os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    if args.period is None:
        args.period = max(2.0, args.trainers / 50.0)
    if args.as_host is not None:
        args.host = args.as_host
        host(args)
    else:
        try:
            orchestrate(args)
        finally:
            if pool is not None:
                pool.release(args.domain)


if __name__ == '__main__':
    main()
