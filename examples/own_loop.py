"""A CleanRL-style loop of your own, supervised by ctrlz (REINFORCE on InvertedPendulum)."""
import gymnasium as gym
import numpy as np
import torch
from ctrlz_msgs_py.client import TrainerLink
from ctrlz_msgs_py.torch_state import load_state_tensors, state_tensors

N, M, EPISODES = 30, 20, 3000
env = gym.make('InvertedPendulum-v5')
policy = torch.nn.ModuleDict({'mean': torch.nn.Sequential(
    torch.nn.Linear(4, 32), torch.nn.Tanh(), torch.nn.Linear(32, 1))})
policy.log_std = torch.nn.Parameter(torch.zeros(1))
optimizer = torch.optim.RMSprop(policy.parameters(), lr=2e-3)
link = TrainerLink('/robot1', algorithm='my-reinforce')  # its own node, spun in a thread
state = lambda: state_tensors({'policy': policy}, {'optimizer': optimizer}, {})  # noqa: E731


def episode(learn: bool) -> float:
    obs, _ = env.reset()
    logps, rewards, done = [], [], False
    while not done:
        mean = policy['mean'](torch.as_tensor(obs, dtype=torch.float32))
        dist = torch.distributions.Normal(mean, policy.log_std.exp())
        action = dist.sample()  # evaluation samples too, as the paper's Algorithm 1
        logps.append(dist.log_prob(action).sum())
        obs, reward, terminated, truncated, _ = env.step(action.numpy())
        rewards.append(reward)
        done = terminated or truncated
    if learn:
        returns = torch.as_tensor(np.cumsum(rewards[::-1])[::-1].copy(), dtype=torch.float32)
        optimizer.zero_grad()
        (-(torch.stack(logps) * returns).sum()).backward()
        optimizer.step()
    return sum(rewards)


for n in range(1, EPISODES + 1):
    link.publish_episode_return(episode(learn=True))
    if n % N == 0:  # freeze, evaluate M episodes, publish (weights first, then the returns)
        with torch.no_grad():
            checkpoint = link.publish_evaluation([episode(learn=False) for _ in range(M)],
                                                 state())
        link.await_decision(checkpoint, timeout_s=2.0)  # the paper's test, before going on
    revert = link.take_revert()  # between episodes: restore what the supervisor asks for
    if revert is not None:
        load_state_tensors(revert.tensors, {'policy': policy}, {'optimizer': optimizer})
        link.confirm_restored(revert, state())
link.finish()  # the supervisor shows the run as finished, not gone
link.close()
