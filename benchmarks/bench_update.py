#!/usr/bin/env python3
"""Per-update time split of our TD3 and DDPG: sample / targets / critic / actor / soft update.

Paper configuration (Hopper-v5 sizes: 11 observations, 3 actions; 400-300, batch 100,
RMSProp, one torch thread), a replay buffer of 20,000 random transitions. Each phase is timed
in thread CPU time (other load on a shared machine shows less than in wall time) around the same
calls :meth:`agent_node.td3.TD3.update` makes; the actor and soft update run every
``policy_freq``-th update and are reported per update (i.e. averaged over all). Both update
paths run, alternating: ``fused`` (the CPU default, :mod:`agent_node.fused`) and ``autograd``
(``fused_update=False``).

    python -m benchmarks.bench_update --updates 1000
"""

import argparse
import sys
import time

import numpy as np
import torch

from agent_node.buffer import ReplayBuffer
from agent_node.td3 import TD3, TD3Config


def split(algo: str, path: str, updates: int, warmup: int = 50):
    make = TD3Config.td3 if algo == 'td3' else TD3Config.ddpg
    agent = TD3(11, 3, -np.ones(3, np.float32), np.ones(3, np.float32),
                make(fused_update=path == 'fused'), seed=0)
    # The same four phases, on the fused path's own methods or the autograd ones.
    steps = agent._fused if path == 'fused' else agent
    rng = np.random.default_rng(0)
    buffer = ReplayBuffer(11, 3, 1_000_000, np.random.default_rng(1))
    for i in range(20_000):
        buffer.add(rng.normal(size=11), rng.uniform(-1, 1, 3), rng.normal(), rng.normal(size=11),
                   i % 50 == 0)
    times = dict(sample=0.0, targets=0.0, critic=0.0, actor=0.0, soft=0.0)
    clock = time.thread_time  # CPU time of this thread: other load on the machine barely shows
    for u in range(warmup + updates):
        if u == warmup:
            times = dict.fromkeys(times, 0.0)
        t0 = clock()
        batch = buffer.sample(agent.config.batch_size)
        t1 = clock()
        agent.n_updates += 1
        y = steps.target_q(batch.next_obs, batch.rewards, batch.not_done)
        t2 = clock()
        steps.critic_step(batch.obs, batch.actions, y)
        t3 = clock()
        times['sample'] += t1 - t0
        times['targets'] += t2 - t1
        times['critic'] += t3 - t2
        if agent.n_updates % agent.config.policy_freq == 0:
            steps.actor_step(batch.obs)
            t4 = clock()
            steps.update_targets()
            times['actor'] += t4 - t3
            times['soft'] += clock() - t4
    return {k: 1e3 * v / updates for k, v in times.items()}


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--updates', type=int, default=1000)
    parser.add_argument('--repeats', type=int, default=3, help='the best total counts')
    parser.add_argument('--flush-denormal', action='store_true')
    parser.add_argument('--paths', nargs='+', default=['fused', 'autograd'],
                        choices=['fused', 'autograd'])
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    if args.flush_denormal:
        torch.set_flush_denormal(True)
    print(f'torch {torch.__version__}, 1 thread; ms per update (best of {args.repeats} '
          f'runs of {args.updates} updates)')
    for algo in ('td3', 'ddpg'):
        runs = {path: [] for path in args.paths}
        for _ in range(args.repeats):  # alternating, so that both paths see the same load
            for path in args.paths:
                runs[path].append(split(algo, path, args.updates))
        for path, splits in runs.items():
            best = min(splits, key=lambda t: sum(t.values()))
            print(f'{algo:<5}{path:<9}' + ''.join(f'{k} {v:6.3f}  ' for k, v in best.items())
                  + f'total {sum(best.values()):6.3f}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
