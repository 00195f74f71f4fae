#!/usr/bin/env python3
"""TD3 updates per second on a GPU: eager kernels against CUDA graph replays.

Paper configuration (Hopper-v5 sizes: 11 observations, 3 actions; 400-300, batch 100, RMSProp),
a replay buffer of 20,000 random transitions on the device. Prints, for TD3 and DDPG:

- updates/s of the eager update (``cuda_graphs=False``) and of the graphed one (the default on
  CUDA), each after a warm-up (target: >= 1,000 TD3 updates/s);
- the largest relative difference of their losses over the first updates from one seed (the
  two draw the same indices and noise, so they compute the same updates);
- environment steps/s of the whole trainer loop (``device='cuda'``, Hopper-v5, no ROS).

Without a CUDA device it says so and exits 0, so that it can sit in ``make bench``.

    python -m benchmarks.bench_gpu --updates 2000 --steps 5000
"""

import argparse
import os
import sys
import time

import numpy as np
import torch

from agent_node.buffer import ReplayBuffer
from agent_node.td3 import TD3, TD3Config


def setup(algo: str, graphs: bool, device: str):
    make = TD3Config.td3 if algo == 'td3' else TD3Config.ddpg
    agent = TD3(11, 3, -np.ones(3, np.float32), np.ones(3, np.float32),
                make(cuda_graphs=graphs), seed=0, device=device)
    rng = np.random.default_rng(0)
    buffer = ReplayBuffer(11, 3, 1_000_000, np.random.default_rng(1), device=device)
    for i in range(20_000):
        buffer.add(rng.normal(size=11), rng.uniform(-1, 1, 3), rng.normal(), rng.normal(size=11),
                   i % 50 == 0)
    return agent, buffer


def rate(agent, buffer, updates: int) -> float:
    for _ in range(50):
        agent.update(buffer)
    torch.cuda.synchronize()
    start = time.perf_counter()
    for _ in range(updates):
        agent.update(buffer)
    torch.cuda.synchronize()
    return updates / (time.perf_counter() - start)


def difference(algo: str, device: str, updates: int = 20) -> float:
    (eager, buf_e), (graphed, buf_g) = setup(algo, False, device), setup(algo, True, device)
    worst = 0.0
    for _ in range(updates):
        a, b = eager.update(buf_e), graphed.update(buf_g)
        for key in a:
            x, y = float(a[key]), float(b[key])
            worst = max(worst, abs(x - y) / max(abs(x), 1e-12))
    return worst


def loop_rate(algo: str, steps: int, device: str) -> float:
    from agent_node.config import TrainerConfig
    from agent_node.loop import TrainingLoop
    loop = TrainingLoop(TrainerConfig(env='Hopper-v5', algo=algo, seed=0, total_steps=steps,
                                      ctrlz=False, device=device, hidden=(400, 300),
                                      batch_size=100, start_steps=1000, run_id='bench-gpu'))
    start = time.perf_counter()
    loop.run()
    elapsed = time.perf_counter() - start
    loop.close()
    return steps / elapsed


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--updates', type=int, default=2000, help='timed updates per variant')
    parser.add_argument('--steps', type=int, default=5000, help='trainer loop steps (0: skip)')
    parser.add_argument('--device', default='cuda')
    args = parser.parse_args(argv)
    if not torch.cuda.is_available():
        print(f'bench_gpu: skipped, no CUDA device (torch {torch.__version__}, built for CUDA '
              f'{torch.version.cuda})')
        return 0
    torch.set_num_threads(1)
    print(f'{torch.cuda.get_device_name(args.device)}, torch {torch.__version__}; load average '
          f'{" ".join(f"{x:.2f}" for x in os.getloadavg())}')
    print(f'{"algo":<6}{"eager upd/s":>13}{"graphed upd/s":>15}{"speed-up":>10}'
          f'{"max rel. loss diff":>20}{"loop steps/s":>14}')
    for algo in ('td3', 'ddpg'):
        eager = rate(*setup(algo, False, args.device), args.updates)
        graphed = rate(*setup(algo, True, args.device), args.updates)
        diff = difference(algo, args.device)
        steps = loop_rate(algo, args.steps, args.device) if args.steps > 1000 else float('nan')
        print(f'{algo:<6}{eager:>13.0f}{graphed:>15.0f}{graphed / eager:>10.2f}'
              f'{diff:>20.1e}{steps:>14.1f}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
