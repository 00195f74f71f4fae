"""The paper's protocol in numbers, shared by every trainer: ours (``agent_node``), a
:class:`~ctrlz_msgs_py.client.TrainerLink` loop and the SB3 callback (:mod:`ctrlz_msgs_py.sb3`).

*Ctrl-Z: Recovering from Instability in Reinforcement Learning* (Dasagi, Bruce, Peynot,
Leitner): "We alternate between training the agent for 30 episodes and evaluating for 20
episodes."
"""

#: N: training episodes between two evaluations.
TRAIN_EPISODES = 30
#: M: evaluation episodes of each frozen policy.
EVAL_EPISODES = 20
