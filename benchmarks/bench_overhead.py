#!/usr/bin/env python3
"""The trainer's steps/s with a supervisor attached against without one.

Both arms run the same trainer node process (Ctrl-Z protocol on: it evaluates and publishes
checkpoints either way), one with a real supervisor process subscribed (storing every checkpoint
to disk and testing every evaluation), one with nobody listening. The figure is the trainer's
steps/s from its episodes.csv, from the first episode row to the last (polled every 50 ms; no
log text is parsed), so start-up is excluded. Arms alternate, A B A B ..., and the ratio of
medians is printed.

Run from the repository root: ``bash scripts/with_env.sh .venv/bin/python -m
benchmarks.bench_overhead`` (after ``make install``); the nodes start with the tooling's
launcher (:mod:`experiments.launch`). The target is a ratio of at least 0.99.
"""

import argparse
import os
from pathlib import Path
import statistics
import tempfile
import time

from experiments.episodes import StepMeter
from experiments.launch import node_argv, NodeProcess


def one_run(args, domain, supervised, workdir):
    params = [f'env:={args.env}', f'algo:={args.algo}', f'total_steps:={args.steps}',
              f'train_episodes:={args.train_episodes}', f'eval_episodes:={args.eval_episodes}',
              'seed:=0', 'progress_period_s:=30.0']
    out = Path(workdir) / f'run-{domain}-{supervised}-{time.monotonic_ns()}'
    params.append(f'output_dir:={out}')
    sup = None
    if supervised:
        sup = NodeProcess(node_argv('ctrlz_ros', 'supervisor', '-p', 'trainers:=["/bench"]',
                                    '-p', f'store_dir:={workdir}/store-{domain}'),
                          domain, Path(workdir) / f'supervisor-{domain}.log')
    trainer = None
    try:
        argv = node_argv('agent_node', 'trainer', '-r', '__ns:=/bench',
                         *[arg for p in params for arg in ('-p', p)])
        trainer = NodeProcess(argv, domain, Path(workdir) / 'trainer.log')
        meter = StepMeter(out / 'episodes.csv')
        deadline = time.monotonic() + 3600
        while trainer.poll() is None and time.monotonic() < deadline:
            meter.poll()
            time.sleep(0.05)
        meter.poll()
        rate = meter.rate()
        if trainer.poll() != 0 or rate != rate:  # NaN: fewer than two episodes seen
            raise SystemExit(f'trainer failed ({trainer.poll()}):\n{trainer.output()[-3000:]}')
        return rate
    finally:
        if trainer is not None:
            trainer.stop()
        if sup is not None:
            sup.stop(timeout=20.0)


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
