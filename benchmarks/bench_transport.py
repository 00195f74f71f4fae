#!/usr/bin/env python3
"""Transport latencies over loopback DDS, printed as medians over repeated runs.

1. checkpoint: a 2 MB safetensors checkpoint, from ``publish`` in this process until the
   supervisor process holds it decoded and verified (the stamp of its debug line "checkpoint N
   held", same machine clock), and until it is durable in the store (the file appears under
   its final name, which happens only after fsync and rename, in the writer thread).
   ``--transport both`` (the default) measures it with Fast DDS's default transports and with
   the shipped shared-memory profile (``share/ctrlz_msgs_py/config/fastdds_shm.xml``,
   via ``FASTRTPS_DEFAULT_PROFILES_FILE``), in alternating rounds, each in a process of its
   own (Fast DDS reads the profile once per process), and prints both side by side.
   ``--segment-size BYTES`` runs the shm transport with a smaller (or larger) segment than the
   profile's 32 MB, from a temporary copy: what a checkpoint needs in flight.
   ``--malloc both`` (the default) does so with the supervisor's ``tune_malloc`` on and off
   (:mod:`ctrlz_ros.core.malloc`), so every round runs four configurations in turn.
2. revert: a ``<ns>/ctrlz/revert`` call from this process to a real trainer node process that
   is training (InvertedPendulum-v5, small networks), from ``call_async`` to the response.

Run from the repository root: ``bash scripts/with_env.sh .venv/bin/python -m
benchmarks.bench_transport`` (after ``make install``); the nodes start with the tooling's
launcher (:mod:`experiments.launch`).
"""

import argparse
import atexit
import json
import os
from pathlib import Path
import re
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from typing import Optional

from ament_index_python.packages import get_package_share_directory
from ctrlz_msgs_py import names
from ctrlz_msgs_py.codec import CheckpointMeta, encode_checkpoint
from ctrlz_msgs_py.convert import (
    checkpoint_to_msg, evaluation_to_msg, revert_request_to_srv, revert_result_from_srv,
)
from ctrlz_msgs_py.polling import poll
from ctrlz_msgs_py.qos import CHECKPOINT_QOS, EVALUATION_QOS
from ctrlz_msgs_py.records import Evaluation, RevertRequest
import numpy as np
import rclpy
from rclpy.executors import SingleThreadedExecutor
from rcl_interfaces.srv import SetParametersAtomically
from std_msgs.msg import Float64MultiArray, UInt8MultiArray

from experiments.launch import node_argv, NodeProcess


#: Fast DDS's default transports, and the shipped shared-memory profile.
TRANSPORTS = ('default', 'shm')
#: Issue 9's target for publish -> held of a 2 MB checkpoint; each report counts the runs under it.
TARGET_S = 0.005
#: The supervisor's allocator: tune_malloc:=true (its default) and false (glibc's thresholds).
MALLOC = ('tuned', 'glibc')


def shm_profile(segment_size: Optional[int] = None) -> str:
    """
    :param segment_size: A shared-memory segment of this many bytes instead of the shipped
        profile's (its message limit cut to match): a copy in a temporary file.
    :return: The path of the installed shared-memory Fast DDS profile, or of that copy.
    """
    path = Path(get_package_share_directory('ctrlz_msgs_py')) / 'config' / 'fastdds_shm.xml'
    if segment_size is None:
        return str(path)
    text, count = re.subn(r'<segment_size>\d+</segment_size>',
                          f'<segment_size>{segment_size}</segment_size>', path.read_text())
    text, limits = re.subn(r'<maxMessageSize>(\d+)</maxMessageSize>', lambda m: (
        f'<maxMessageSize>{min(int(m.group(1)), segment_size)}</maxMessageSize>'), text)
    if (count, limits) != (1, 1):
        raise SystemExit(f'{path}: expected one segment_size and one maxMessageSize')
    with tempfile.NamedTemporaryFile('w', suffix='.xml', prefix='ctrlz_shm_', delete=False) as f:
        f.write(text)
    atexit.register(os.unlink, f.name)  # the children that read it have ended by then
    return f.name


def transport_env(transport: str, segment_size: Optional[int] = None) -> dict:
    """:return: This process's environment with ``transport``'s Fast DDS profile (or none)."""
    env = {k: v for k, v in os.environ.items() if k != 'FASTRTPS_DEFAULT_PROFILES_FILE'}
    if transport == 'shm':
        env['FASTRTPS_DEFAULT_PROFILES_FILE'] = shm_profile(segment_size)
    return env


def spread(held) -> str:
    """:return: The p90 of ``held`` (s) and how many runs were under :data:`TARGET_S`, as text."""
    p90 = statistics.quantiles(held, n=10)[-1] if len(held) > 1 else held[0]
    under = sum(1 for h in held if h < TARGET_S)
    return f'p90 {p90 * 1e3:.1f} ms, {under}/{len(held)} under {TARGET_S * 1e3:g} ms'


def start(pkg, exe, params, domain, log_path, *extra):
    argv = node_argv(pkg, exe, *[arg for p in params for arg in ('-p', p)], *extra)
    return NodeProcess(argv, domain, log_path)


def held_stamp(log_path: Path, checkpoint_id: int):
    """
    :return: ``(wall time, ms in the callback)`` of the supervisor's "checkpoint N held" line,
        or None.
    """
    pattern = re.compile(r'\[(\d+\.\d+)\] \[ctrlz_supervisor\]: /bench: checkpoint '
                         + str(checkpoint_id) + r' held \(\d+ bytes, (\d+\.\d+) ms')
    match = pattern.search(log_path.read_text(errors='replace'))
    return (float(match.group(1)), float(match.group(2))) if match else None


def stop(proc):
    proc.stop(timeout=10.0)


def wait(predicate, timeout, what):
    if not poll(predicate, timeout, 0.0005):
        raise SystemExit(f'timed out waiting for {what}')


def bench_checkpoint(node, domain, repeats, size_mb, workdir, malloc='tuned'):
    store = Path(workdir) / 'store'
    log = Path(workdir) / 'supervisor.log'
    sup = start('ctrlz_ros', 'supervisor',
                ['trainers:=["/bench"]', f'store_dir:={store}', 'threshold:=0.0',
                 f'tune_malloc:={str(malloc == "tuned").lower()}'], domain,
                log, '--log-level', 'ctrlz_supervisor:=debug')
    try:
        ev_pub = node.create_publisher(Float64MultiArray, names.evaluation_topic('/bench'),
                                       EVALUATION_QOS)
        ck_pub = node.create_publisher(UInt8MultiArray, names.checkpoint_topic('/bench'),
                                       CHECKPOINT_QOS)
        wait(lambda: ck_pub.get_subscription_count() and ev_pub.get_subscription_count(),
             30, 'the supervisor')
        rng = np.random.default_rng(0)
        n = size_mb * 1024 * 1024 // 4
        times, held, callback = [], [], []
        for i in range(repeats + 1):  # the first is a warm-up
            weights = rng.standard_normal(n).astype(np.float32)
            blob = encode_checkpoint({'actor.weight': weights},
                                     CheckpointMeta(i, 'bench', i, 'bench'))
            ev_pub.publish(evaluation_to_msg(Evaluation(i, (float(i),) * 20)))
            journal = store / 'bench' / 'journal.jsonl'
            wait(lambda: journal.exists()
                 and f'"checkpoint_id":{i},'.encode() in journal.read_bytes(), 30,
                 f'evaluation {i}')
            msg = checkpoint_to_msg(i, blob)
            path = store / 'bench' / 'checkpoints' / f'{i:010d}.safetensors'
            wall0 = time.time()
            t0 = time.perf_counter()
            ck_pub.publish(msg)
            wait(path.exists, 30, f'checkpoint {i}')
            if i:
                times.append(time.perf_counter() - t0)
                wait(lambda: held_stamp(log, i) is not None, 10, f'checkpoint {i} held')
                stamp, in_callback = held_stamp(log, i)
                held.append(stamp - wall0)
                callback.append(in_callback / 1e3)
        assert path.stat().st_size == len(blob)
        return times, held, callback, len(blob)
    finally:
        stop(sup)


def bench_revert(node, domain, repeats, workdir):
    out = Path(workdir) / 'trainer'
    trainer = start('agent_node', 'trainer', [
        'env:=InvertedPendulum-v5', 'algo:=td3', 'total_steps:=1000000', 'train_episodes:=2',
        'eval_episodes:=2', 'hidden:=[32, 32]', 'start_steps:=100', f'output_dir:={out}',
    ], domain, Path(workdir) / 'trainer.log')
    try:
        client = node.create_client(SetParametersAtomically, names.revert_service('/'))
        wait(client.service_is_ready, 60, 'the trainer revert service')
        times, answers = [], set()
        for i in range(repeats + 1):
            # An unknown checkpoint id: answered (refused) at once, training goes on.
            request = revert_request_to_srv(RevertRequest(10 ** 9 + i, 'latency benchmark'))
            t0 = time.perf_counter()
            future = client.call_async(request)
            wait(future.done, 30, 'a revert response')
            if i:
                times.append(time.perf_counter() - t0)
            answers.add(revert_result_from_srv(future.result()).successful)
        assert trainer.poll() is None, 'trainer died'
        return times, answers
    finally:
        stop(trainer)


def compare(args) -> None:
    """Run the checkpoint benchmark per configuration in alternating rounds; print all."""
    transports = TRANSPORTS if args.transport == 'both' else (args.transport,)
    mallocs = MALLOC if args.malloc == 'both' else (args.malloc,)
    configs = [(t, m) for t in transports for m in mallocs]
    results = {c: {'held': [], 'callback': [], 'durable': []} for c in configs}
    for round_ in range(args.rounds):
        for transport, malloc in configs:
            child = subprocess.run(
                [sys.executable, '-m', 'benchmarks.bench_transport', '--transport', transport,
                 '--malloc', malloc, '--repeats', str(args.repeats), '--size-mb',
                 str(args.size_mb), '--domain', str(args.domain), '--skip-revert', '--json',
                 *(['--segment-size', str(args.segment_size)] if args.segment_size else [])],
                env=transport_env(transport), capture_output=True, text=True, timeout=600)
            if child.returncode != 0:
                raise SystemExit(f'{transport}/{malloc} round {round_ + 1} failed:\n'
                                 f'{child.stdout}{child.stderr}')
            figures = json.loads(child.stdout.strip().splitlines()[-1])
            for name, values in results[transport, malloc].items():
                values.extend(figures[name])
            print(f'round {round_ + 1} {transport}/{malloc}: held median '
                  f'{statistics.median(figures["held"]) * 1e3:.1f} ms', flush=True)
    print(f'load average {" ".join(f"{x:.2f}" for x in os.getloadavg())}')
    medians = {}
    for (transport, malloc), figures in results.items():
        held, callback, durable = figures['held'], figures['callback'], figures['durable']
        medians[transport, malloc] = statistics.median(held)
        print(f'{transport:7s} {malloc:5s} checkpoint ({args.size_mb} MB) publish -> held: '
              f'median {statistics.median(held) * 1e3:.1f} ms (min {min(held) * 1e3:.1f}, '
              f'max {max(held) * 1e3:.1f}; {spread(held)}) over {len(held)}; the callback median '
              f'{statistics.median(callback) * 1e3:.2f} ms; durable median '
              f'{statistics.median(durable) * 1e3:.1f} ms')
    for malloc in mallocs:
        if len(transports) == 2:
            print(f'{malloc}: shm / default held median: '
                  f'{medians["shm", malloc] / medians["default", malloc]:.2f}')
    for transport in transports:
        if len(mallocs) == 2:
            print(f'{transport}: tuned / glibc held median: '
                  f'{medians[transport, "tuned"] / medians[transport, "glibc"]:.2f}')


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--repeats', type=int, default=20)
    parser.add_argument('--size-mb', type=int, default=2)
    parser.add_argument('--domain', type=int, default=int(os.environ.get('ROS_DOMAIN_ID', 57)))
    parser.add_argument('--skip-revert', action='store_true')
    parser.add_argument('--transport', choices=(*TRANSPORTS, 'both'), default='both',
                        help='Fast DDS transports for the checkpoint benchmark (default: both, '
                        'side by side)')
    parser.add_argument('--malloc', choices=(*MALLOC, 'both'), default='both',
                        help="the supervisor's tune_malloc on (tuned), off (glibc), or both "
                        'side by side (the default)')
    parser.add_argument('--rounds', type=int, default=2,
                        help='with both of either: alternating rounds per configuration')
    parser.add_argument('--segment-size', type=int, default=None, metavar='BYTES',
                        help="the shm transport with a segment of BYTES instead of the shipped "
                        "profile's 32 MB (a temporary copy of the profile; what a checkpoint "
                        'needs in flight)')
    parser.add_argument('--json', action='store_true', help=argparse.SUPPRESS)
    args = parser.parse_args()
    os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    if args.transport == 'both' or args.malloc == 'both':
        compare(args)
        if args.skip_revert:
            return
    else:
        # Before rclpy.init: Fast DDS reads the profile when this process's participant starts,
        # and the supervisor inherits it.
        env = transport_env(args.transport, args.segment_size)
        os.environ.pop('FASTRTPS_DEFAULT_PROFILES_FILE', None)
        os.environ.update(env)

    context = rclpy.Context()
    rclpy.init(context=context, domain_id=args.domain)
    executor = SingleThreadedExecutor(context=context)
    node = rclpy.create_node('ctrlz_bench', context=context)
    executor.add_node(node)
    done = threading.Event()

    def spin():
        while not done.is_set():
            executor.spin_once(timeout_sec=0.01)

    spinner = threading.Thread(target=spin, daemon=True)
    spinner.start()
    try:
        with tempfile.TemporaryDirectory() as workdir:
            if args.transport != 'both' and args.malloc != 'both':
                report_checkpoint(node, args, workdir)
            if not args.skip_revert:
                times, answers = bench_revert(node, args.domain, args.repeats, workdir)
                print(f'revert call -> response from a training trainer ({len(times)} runs): '
                      f'median {statistics.median(times) * 1e3:.1f} ms, '
                      f'min {min(times) * 1e3:.1f} ms, max {max(times) * 1e3:.1f} ms')
    finally:
        done.set()
        spinner.join(5)
        node.destroy_node()
        executor.shutdown()
        rclpy.try_shutdown(context=context)


def report_checkpoint(node, args, workdir) -> None:
    times, held, callback, size = bench_checkpoint(node, args.domain, args.repeats,
                                                   args.size_mb, workdir, args.malloc)
    if args.json:
        print(json.dumps({'held': held, 'callback': callback, 'durable': times}))
        return
    print(f'load average {" ".join(f"{x:.2f}" for x in os.getloadavg())}')
    print(f'checkpoint publish -> decoded, verified, held by the supervisor '
          f'({size / 1e6:.2f} MB, {len(held)} runs, {args.transport} transport'
          f'{f" ({args.segment_size} B segment)" if args.segment_size else ""}, {args.malloc} '
          f'malloc): median '
          f'{statistics.median(held) * 1e3:.1f} ms, min {min(held) * 1e3:.1f} ms, '
          f'max {max(held) * 1e3:.1f} ms; {spread(held)}')
    print(f'  of which in the supervisor\'s callback (unwrap, verify, hold, queue): median '
          f'{statistics.median(callback) * 1e3:.2f} ms, max {max(callback) * 1e3:.2f} ms'
          '; the rest is the DDS transfer of the message')
    print(f'checkpoint publish -> durable in the store (fsync, off the executor): '
          f'median {statistics.median(times) * 1e3:.1f} ms, '
          f'min {min(times) * 1e3:.1f} ms, max {max(times) * 1e3:.1f} ms')


if __name__ == '__main__':
    main()
