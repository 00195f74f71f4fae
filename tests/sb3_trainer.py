"""An SB3 TD3 learner supervised through CtrlZCallback, small enough for the conformance kit:
``python tests/sb3_trainer.py /namespace`` (as examples/sb3_td3.py, on InvertedPendulum-v5,
with the restored checkpoint re-evaluated so that the kit can see a restore)."""
import sys

import gymnasium as gym
import numpy as np
from stable_baselines3 import TD3
from stable_baselines3.common.noise import NormalActionNoise
import torch

from ctrlz_msgs_py.client import TrainerLink
from ctrlz_msgs_py.sb3 import CtrlZCallback

torch.set_num_threads(1)
env = gym.make('InvertedPendulum-v5')
model = TD3('MlpPolicy', env, learning_starts=100, batch_size=32, seed=0,
            policy_kwargs=dict(net_arch=[16, 16]),
            action_noise=NormalActionNoise(np.zeros(1), 0.1 * np.ones(1)))
link = TrainerLink(sys.argv[1], algorithm='sb3-td3')
ctrlz = CtrlZCallback(link, gym.make('InvertedPendulum-v5'), train_episodes=3,
                      eval_episodes=3, reevaluate_reverts=True, seed=0)
try:
    model.learn(10_000_000, callback=ctrlz)
except KeyboardInterrupt:
    pass
finally:
    link.close()
