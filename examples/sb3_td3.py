"""Stable-Baselines3 TD3 supervised by ctrlz: one callback."""
import gymnasium as gym
import numpy as np
from stable_baselines3 import TD3
from stable_baselines3.common.noise import NormalActionNoise
from ctrlz_msgs_py.client import TrainerLink
from ctrlz_msgs_py.sb3 import CtrlZCallback

ENV = 'Hopper-v5'
env = gym.make(ENV)
model = TD3('MlpPolicy', env, learning_rate=2e-3, batch_size=100, seed=0,
            policy_kwargs=dict(net_arch=[400, 300]),
            action_noise=NormalActionNoise(np.zeros(3), 0.1 * np.ones(3)))
link = TrainerLink('/hopper', algorithm='sb3-td3')  # publishers, revert service, own node
ctrlz = CtrlZCallback(link, gym.make(ENV),  # a separate env for the evaluation episodes
                      train_episodes=30, eval_episodes=20, seed=0)
model.learn(200_000, callback=ctrlz)  # evaluations published, reverts restored in place
print(ctrlz.state())  # {'evaluations': ..., 'eval_steps': ..., 'reverts': ..., ...}
link.close()
