#!/usr/bin/env python3
"""The trainer's steps/s with a supervisor attached against without one.

Both arms run the same trainer node process (Ctrl-Z protocol on: it evaluates and publishes
checkpoints either way), one with a real supervisor process subscribed (storing every checkpoint
to disk and testing every evaluation), one with nobody listening. The figure is the trainer's own
training time (its closing log line: steps over the wall time of the training loop), so start-up
is excluded. Arms alternate, A B A B ..., and the ratio of medians is printed.

Run: ``bash scripts/with_env.sh .venv/bin/python benchmarks/bench_overhead.py`` (after
``make install``). The target is a ratio of at least 0.99.
"""

import argparse
import os
from pathlib import Path
import re
import signal
import statistics
import subprocess
import sys
import tempfile

from ament_index_python.packages import get_package_prefix

DONE = re.compile(r'(\d+) steps in ([\d.]+) s \(([\d.]+) steps/s\)')


def exe(pkg, name):
    return str(Path(get_package_prefix(pkg)) / 'lib' / pkg / name)


def env_for(domain):
    return dict(os.environ, ROS_DOMAIN_ID=str(domain), ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST',
                PATH=os.pathsep.join([str(Path(sys.executable).parent), os.environ['PATH']]))


def one_run(args, domain, supervised, workdir):
    params = [f'env:={args.env}', f'algo:={args.algo}', f'total_steps:={args.steps}',
              f'train_episodes:={args.train_episodes}', f'eval_episodes:={args.eval_episodes}',
              'seed:=0', 'progress_period_s:=30.0']
    sup = None
    if supervised:
        sup = subprocess.Popen(
            [exe('ctrlz_ros', 'supervisor'), '--ros-args', '-p', 'trainers:=["/bench"]',
             '-p', f'store_dir:={workdir}/store-{domain}'],
            env=env_for(domain), stdout=subprocess.DEVNULL, stderr=subprocess.STDOUT,
            start_new_session=True)
    try:
        argv = [exe('agent_node', 'trainer'), '--ros-args', '-r', '__ns:=/bench']
        for p in params:
            argv += ['-p', p]
        out = subprocess.run(argv, env=env_for(domain), capture_output=True, text=True,
                             timeout=3600)
        match = DONE.search(out.stdout + out.stderr)
        if out.returncode != 0 or not match:
            raise SystemExit(f'trainer failed ({out.returncode}):\n'
                             f'{(out.stdout + out.stderr)[-3000:]}')
        return float(match.group(3))
    finally:
        if sup is not None:
            os.killpg(sup.pid, signal.SIGINT)
            sup.wait(20)


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--env', default='Hopper-v5')
    parser.add_argument('--algo', default='td3')
    parser.add_argument('--steps', type=int, default=10_000)
    parser.add_argument('--train-episodes', type=int, default=30)
    parser.add_argument('--eval-episodes', type=int, default=20)
    parser.add_argument('--pairs', type=int, default=3, help='A/B pairs to alternate')
    parser.add_argument('--domain', type=int, default=int(os.environ.get('ROS_DOMAIN_ID', 58)))
    args = parser.parse_args()
    rates = {True: [], False: []}
    with tempfile.TemporaryDirectory() as workdir:
        for i in range(args.pairs):
            for supervised in (True, False):
                rate = one_run(args, args.domain, supervised, workdir)
                rates[supervised].append(rate)
                print(f'pair {i + 1}/{args.pairs} {"with" if supervised else "without"} '
                      f'supervisor: {rate:.1f} steps/s', flush=True)
    with_sup, without = statistics.median(rates[True]), statistics.median(rates[False])
    print(f'{args.algo} on {args.env}, {args.steps} steps, N={args.train_episodes} '
          f'M={args.eval_episodes}: median {with_sup:.1f} steps/s with the supervisor, '
          f'{without:.1f} without; ratio {with_sup / without:.3f}')


if __name__ == '__main__':
    main()
