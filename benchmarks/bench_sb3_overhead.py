#!/usr/bin/env python3
"""Stable-Baselines3 TD3's steps/s with CtrlZCallback and a real supervisor attached, against
the same model without them.

Both arms train the same SB3 TD3 (400-300 networks, batch 100, one update per step, one torch
thread) in this process. The supervised arm adds :class:`ctrlz_msgs_py.sb3.CtrlZCallback`
(N=30, M=20 by default) publishing through a :class:`ctrlz_msgs_py.client.TrainerLink` to a
real supervisor process in a ROS domain of its own. Its figure excludes the evaluation
episodes, as the issue asks: training steps over (wall time - time spent in evaluation
episodes), so what is measured is the cost of the callback, of encoding and publishing the
checkpoints (counted), and of the supervisor on training. The clock starts once the supervisor
is up and subscribed (its start-up is not training). Arms alternate A B A B ..., and the ratio
of medians is printed with the load average, per wall second and per CPU second of the
training process (all its threads; on a machine whose cores are shared the CPU figure is the
steadier one, and the supervisor's CPU, another process, is not in it). The target is a ratio of
at least 0.97.

Run from the repository root (after ``make install sb3-deps``)::

    bash scripts/with_env.sh .venv/bin/python -m benchmarks.bench_sb3_overhead --steps 6000
"""

import argparse
import os
from pathlib import Path
import statistics
import tempfile
import threading
import time
from typing import Tuple

import gymnasium as gym
import numpy as np
import rclpy
from rclpy.executors import SingleThreadedExecutor
from stable_baselines3 import TD3
from stable_baselines3.common.noise import NormalActionNoise
import torch

from ctrlz_msgs_py.client import TrainerLink
from ctrlz_msgs_py.sb3 import CtrlZCallback
from experiments.domains import DomainPool
from experiments.launch import node_argv, NodeProcess


class TimedCallback(CtrlZCallback):
    """CtrlZCallback that also measures the wall time of its evaluation episodes (excluded)
    and of the rest of each evaluation: state, encoding, publishing (counted, shown)."""

    eval_seconds = 0.0
    eval_cpu_seconds = 0.0
    publish_seconds = 0.0

    def _run_evaluation(self):
        start, cpu = time.perf_counter(), time.process_time()
        returns = super()._run_evaluation()
        self.eval_seconds += time.perf_counter() - start
        self.eval_cpu_seconds += time.process_time() - cpu
        return returns

    def _evaluate(self):
        start, before = time.perf_counter(), self.eval_seconds
        super()._evaluate()
        self.publish_seconds += time.perf_counter() - start - (self.eval_seconds - before)


def one_run(args, supervised: bool, workdir: Path, domain: int) -> Tuple[float, float]:
    """:return: Training steps per wall second and per CPU second of this process (all its
        threads: the link's executor and DDS included), evaluation episodes excluded."""
    torch.set_num_threads(1)
    env = gym.make(args.env)
    act_dim = env.action_space.shape[0]
    model = TD3('MlpPolicy', env, learning_starts=1000, batch_size=100, train_freq=1,
                gradient_steps=1, policy_kwargs=dict(net_arch=[400, 300]), seed=0,
                action_noise=NormalActionNoise(np.zeros(act_dim), 0.1 * np.ones(act_dim)))
    if not supervised:
        start, cpu = time.perf_counter(), time.process_time()
        model.learn(args.steps)
        return (args.steps / (time.perf_counter() - start),
                args.steps / (time.process_time() - cpu))

    sup = NodeProcess(node_argv('ctrlz_ros', 'supervisor', '-p', 'trainers:=["/bench"]',
                                '-p', f'store_dir:={workdir}/store-{domain}'),
                      domain, workdir / f'supervisor-{domain}.log')
    context = rclpy.Context()
    rclpy.init(context=context, domain_id=domain)
    executor = SingleThreadedExecutor(context=context)
    try:
        node = rclpy.create_node('bench_sb3', namespace='/bench', context=context)
        executor.add_node(node)
        threading.Thread(target=executor.spin, daemon=True).start()
        link = TrainerLink(node, algorithm='sb3-td3')
        callback = TimedCallback(link, gym.make(args.env), train_episodes=args.train_episodes,
                                 eval_episodes=args.eval_episodes, seed=0)
        deadline = time.monotonic() + 60
        while link._evaluation_pub.get_subscription_count() == 0:
            if time.monotonic() > deadline:
                raise RuntimeError('the supervisor did not subscribe within 60 s')
            time.sleep(0.1)
        start, cpu = time.perf_counter(), time.process_time()
        model.learn(args.steps, callback=callback)
        elapsed = time.perf_counter() - start - callback.eval_seconds
        cpu_elapsed = time.process_time() - cpu - callback.eval_cpu_seconds
        print(f'  supervised: {len(callback.evaluations)} evaluations, {callback.eval_steps} '
              f'evaluation steps in {callback.eval_seconds:.1f} s (excluded), publishing '
              f'{callback.publish_seconds:.2f} s (counted), {link.reverts} reverts, '
              f'load {os.getloadavg()[0]:.1f}', flush=True)
        return args.steps / elapsed, args.steps / cpu_elapsed
    finally:
        executor.shutdown()
        rclpy.try_shutdown(context=context)
        sup.stop(timeout=20.0)


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--env', default='Hopper-v5')
    parser.add_argument('--steps', type=int, default=6000)
    parser.add_argument('--train-episodes', type=int, default=30)
    parser.add_argument('--eval-episodes', type=int, default=20)
    parser.add_argument('--pairs', type=int, default=2)
    args = parser.parse_args()
    os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    # A domain of the tests' range (10..139), never one of the experiment grids' (140..229).
    pool = DomainPool(10, 139)
    domain = pool.acquire()
    plain, supervised = [], []
    with tempfile.TemporaryDirectory(prefix='ctrlz-bench-sb3-') as tmp:
        for pair in range(args.pairs):
            plain.append(one_run(args, False, Path(tmp), domain))
            print(f'pair {pair}: SB3 TD3 alone {plain[-1][0]:.1f} steps/s, '
                  f'{plain[-1][1]:.1f} steps/CPU-s (load {os.getloadavg()[0]:.1f})', flush=True)
            supervised.append(one_run(args, True, Path(tmp), domain))
            print(f'pair {pair}: with CtrlZCallback + supervisor {supervised[-1][0]:.1f} steps/s, '
                  f'{supervised[-1][1]:.1f} steps/CPU-s (evaluation excluded)', flush=True)
    for i, unit in enumerate(('steps/s', 'steps/CPU-s')):
        a = statistics.median(p[i] for p in plain)
        b = statistics.median(s[i] for s in supervised)
        print(f'{args.env}, {args.steps} steps, N={args.train_episodes}, M={args.eval_episodes}: '
              f'alone {a:.1f} {unit}, supervised {b:.1f} {unit}, ratio {b / a:.3f} '
              f'(target >= 0.97); pair ratios '
              + ', '.join(f'{s[i] / p[i]:.3f}' for p, s in zip(plain, supervised))
              + f'; load {os.getloadavg()[0]:.1f}')
    pool.release(domain)


if __name__ == '__main__':
    main()
