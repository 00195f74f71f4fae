"""Environment steps per second of our TD3 and DDPG against Stable-Baselines3's, like for like.

Both sides run the same learning problem in-process on one CPU thread: Hopper-v5, 400-300
networks, batch 100, one gradient step per environment step after the same random warm-up,
RMSProp with the same learning rate (SB3's default optimizer is Adam: configured here),
Gaussian exploration noise 0.1, and for TD3 policy delay 2 with target noise 0.2 clipped 0.5
(SB3's DDPG is its TD3 with one critic, no target noise and delay 1, as ours). Ours runs in
its own protocol driver, :class:`agent_node.loop.TrainingLoop`, with ``ctrlz=False`` (the
baseline: no evaluation phases), so both time training only. Timing covers ``run()`` /
``learn()``, not construction.

    python -m benchmarks.bench_trainer               # 20,000 steps per run
    python -m benchmarks.bench_trainer --steps 3000  # a quick check

Needs ``stable-baselines3`` (not a dependency of ctrlz). On a shared machine, steps/s move
with the load: compare the ratio, and rerun with ``--repeats`` to take the best of several.
"""

import argparse
import os
import platform
import time

import numpy as np
import torch

from agent_node.config import TrainerConfig
from agent_node.events import EpisodeRecord
from agent_node.loop import TrainingLoop

LR = 1e-3
BATCH = 100
NET = (400, 300)
NOISE = 0.1


def run_ours(algo: str, env_id: str, steps: int, start_steps: int, seed: int):
    returns = []
    loop = TrainingLoop(
        TrainerConfig(env=env_id, algo=algo, seed=seed, total_steps=steps, ctrlz=False,
                      lr=LR, optimizer='rmsprop', batch_size=BATCH, hidden=NET,
                      expl_noise=NOISE, start_steps=start_steps, run_id='bench'),
        [lambda event: isinstance(event, EpisodeRecord) and returns.append(event.return_)])
    start, cpu = time.perf_counter(), time.process_time()
    loop.run()
    elapsed, cpu = time.perf_counter() - start, time.process_time() - cpu
    loop.close()
    assert loop.updates == steps - start_steps, (loop.updates, steps - start_steps)
    return steps / elapsed, returns, steps / cpu


def run_sb3(algo: str, env_id: str, steps: int, start_steps: int, seed: int):
    import gymnasium as gym
    from stable_baselines3 import DDPG, TD3
    from stable_baselines3.common.noise import NormalActionNoise

    env = gym.make(env_id)
    act_dim = env.action_space.shape[0]
    common = dict(
        learning_rate=LR, buffer_size=1_000_000, learning_starts=start_steps, batch_size=BATCH,
        tau=0.005, gamma=0.99, train_freq=1, gradient_steps=1,
        action_noise=NormalActionNoise(np.zeros(act_dim), NOISE * np.ones(act_dim)),
        policy_kwargs=dict(net_arch=list(NET), optimizer_class=torch.optim.RMSprop),
        seed=seed, device='cpu', verbose=0)
    if algo == 'td3':
        model = TD3('MlpPolicy', env, policy_delay=2, target_policy_noise=0.2,
                    target_noise_clip=0.5, **common)
    else:
        model = DDPG('MlpPolicy', env, **common)
    start, cpu = time.perf_counter(), time.process_time()
    model.learn(total_timesteps=steps)
    elapsed, cpu = time.perf_counter() - start, time.process_time() - cpu
    returns = [info['r'] for info in model.ep_info_buffer]  # the last 100 episodes
    env.close()
    return steps / elapsed, returns, steps / cpu


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--steps', type=int, default=20_000, help='environment steps per run')
    parser.add_argument('--env', default='Hopper-v5')
    parser.add_argument('--algos', nargs='+', default=['td3', 'ddpg'], choices=['td3', 'ddpg'])
    parser.add_argument('--start-steps', type=int, default=1000,
                        help='random warm-up steps, without updates (Fujimoto et al.: 1000)')
    parser.add_argument('--seed', type=int, default=0)
    parser.add_argument('--repeats', type=int, default=3, help='runs per side; the best counts')
    args = parser.parse_args(argv)
    if args.steps <= args.start_steps:
        parser.error('--steps must exceed --start-steps')

    torch.set_num_threads(1)
    import stable_baselines3
    print(f'{args.env}, {args.steps} steps per run ({args.start_steps} random, then one update '
          f'per step), batch {BATCH}, {NET[0]}-{NET[1]}, RMSprop lr {LR}, 1 torch thread')
    print(f'python {platform.python_version()}, torch {torch.__version__}, '
          f'stable-baselines3 {stable_baselines3.__version__}, {platform.processor() or "cpu"}')

    print(f'load average before: {" ".join(f"{x:.2f}" for x in os.getloadavg())}')
    rows = []
    for algo in args.algos:
        ours, sb3 = [], []
        for _ in range(args.repeats):
            ours.append(run_ours(algo, args.env, args.steps, args.start_steps, args.seed))
            sb3.append(run_sb3(algo, args.env, args.steps, args.start_steps, args.seed))
        best_ours, best_sb3 = max(ours, key=lambda r: r[0]), max(sb3, key=lambda r: r[0])
        rows.append((algo, best_ours, best_sb3, max(r[2] for r in ours), max(r[2] for r in sb3)))
        print(f'{algo}: ours ' + ', '.join(f'{r[0]:.1f}' for r in ours) + ' steps/s; SB3 '
              + ', '.join(f'{r[0]:.1f}' for r in sb3), flush=True)

    print()
    print(f'load average after: {" ".join(f"{x:.2f}" for x in os.getloadavg())}')
    print(f'{"algo":<6}{"ours steps/s":>14}{"SB3 steps/s":>14}{"ratio":>8}'
          f'{"ours /cpu-s":>13}{"SB3 /cpu-s":>12}{"ratio":>8}'
          f'{"ours last-10 return":>22}{"SB3 last-10 return":>21}')
    for algo, (ours_rate, ours_returns, _), (sb3_rate, sb3_returns, _), ours_cpu, sb3_cpu in rows:
        print(f'{algo:<6}{ours_rate:>14.1f}{sb3_rate:>14.1f}{ours_rate / sb3_rate:>8.2f}'
              f'{ours_cpu:>13.1f}{sb3_cpu:>12.1f}{ours_cpu / sb3_cpu:>8.2f}'
              f'{np.mean(ours_returns[-10:]):>22.1f}{np.mean(sb3_returns[-10:]):>21.1f}')
    print('ratio = ours / SB3 (above 1: ours is faster); best of the repeats per side. '
          '/cpu-s: steps per second of process CPU time, less sensitive to other load. '
          'Returns are of training episodes (with exploration noise), a sanity check only.')


if __name__ == '__main__':
    main()
