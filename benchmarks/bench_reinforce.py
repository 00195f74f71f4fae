#!/usr/bin/env python3
"""Environment steps per second of our REINFORCE in its protocol driver, without ROS.

The demo's configuration: InvertedPendulum-v5, 32-32 Gaussian policy, lr 0.002, the Ctrl-Z
schedule (N = 30 training, M = 20 sampled evaluation episodes) in
:class:`agent_node.loop.TrainingLoop`, one torch thread. Prints wall-clock steps/s and steps
per CPU-second (less sensitive to other load on a shared machine), best of ``--repeats``.

    python -m benchmarks.bench_reinforce --steps 20000
"""

import argparse
import os
import sys
import time

import torch

from agent_node.config import TrainerConfig
from agent_node.loop import TrainingLoop


def run(steps: int, seed: int):
    loop = TrainingLoop(TrainerConfig(env='InvertedPendulum-v5', algo='reinforce', seed=seed,
                                      total_steps=steps, lr=0.002, run_id='bench'))
    start, cpu = time.perf_counter(), time.process_time()
    loop.run()
    elapsed, cpu = time.perf_counter() - start, time.process_time() - cpu
    loop.close()
    return steps / elapsed, steps / cpu, loop.learner.n_updates


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--steps', type=int, default=20_000)
    parser.add_argument('--repeats', type=int, default=3)
    parser.add_argument('--seed', type=int, default=0)
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    print(f'REINFORCE, InvertedPendulum-v5, {args.steps} steps per run, N=30, M=20; '
          f'load average {" ".join(f"{x:.2f}" for x in os.getloadavg())}')
    runs = [run(args.steps, args.seed) for _ in range(args.repeats)]
    for wall, cpu, updates in runs:
        print(f'  {wall:8.1f} steps/s   {cpu:8.1f} steps/cpu-s   {updates} updates')
    print(f'best: {max(r[0] for r in runs):.1f} steps/s, {max(r[1] for r in runs):.1f} '
          f'steps/cpu-s; load average after {" ".join(f"{x:.2f}" for x in os.getloadavg())}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
