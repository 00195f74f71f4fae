"""TD3's update as CUDA graph replays: the ``device:=cuda`` fast path.

At batch 100 and 400-300 networks one update is a few hundred small kernels, so on a GPU its time
is the CPU launching them, not the GPU running them. A CUDA graph records the kernels of one
update once and replays them with a single launch.

What a graph may not hold is drawn eagerly before each replay, into tensors the graph reads: the
minibatch indices (:meth:`ReplayBuffer.draw_indices`, on the device from the buffer's generator)
and the standard normal draws of the target smoothing noise (from :attr:`TD3.noise_generator`,
the same stream the eager update draws). The replay then gathers the minibatch from the
buffer's device copy and runs exactly :meth:`TD3.update`'s maths: target, critic step, and on
delayed steps the actor step and the soft updates, so there are two graphs (with and without the
actor). The optimizers are ``capturable`` (step counts on the device).

The first ``warmup`` updates run eagerly on a side stream (as the PyTorch recipe requires:
optimizer state and library workspaces are created then, outside any graph); they are real
updates. A load of a checkpoint replaces the optimizers' state tensors, which the graphs point
to, so :meth:`GraphedUpdate.reset` drops the graphs and the next updates capture new ones.

Only constructed on a CUDA device (``TD3Config.cuda_graphs``); ``benchmarks/bench_gpu.py``
compares it with the eager update, values and speed.
"""

from typing import Dict

import torch


class GraphedUpdate:
    """
    :param agent: The TD3 whose :meth:`TD3.update` this replaces on a CUDA device.
    :param warmup: Eager updates before the first capture.
    :param use_graphs: False runs the same static-tensor update eagerly (for checks on a CPU).
    """

    def __init__(self, agent, warmup: int = 3, use_graphs: bool = True):
        self.agent = agent
        self.warmup = warmup
        self.use_graphs = use_graphs
        device = agent.device
        batch, act_dim = agent.config.batch_size, agent.action_low.numel()
        self.indices = torch.zeros(batch, dtype=torch.long, device=device)
        self.noise = torch.zeros(batch, act_dim, device=device)
        self.reset()

    def reset(self) -> None:
        """Forget the captured graphs (after the learner's state was replaced)."""
        self._graphs: Dict[bool, torch.cuda.CUDAGraph] = {}
        self._outputs: Dict[bool, Dict[str, torch.Tensor]] = {}
        self._eager_left = self.warmup

    def update(self, buffer) -> Dict[str, torch.Tensor]:
        """One gradient step, as :meth:`TD3.update`; :return: its losses (copies)."""
        agent = self.agent
        agent.n_updates += 1
        delayed = agent.n_updates % agent.config.policy_freq == 0
        buffer.draw_indices(self.indices)
        if agent.config.policy_noise > 0:
            torch.randn(self.noise.shape, generator=agent.noise_generator,
                        device=agent.device, out=self.noise)
        if not self.use_graphs:
            return self._step(buffer, delayed)
        if self._eager_left > 0:
            self._eager_left -= 1
            side = torch.cuda.Stream()
            side.wait_stream(torch.cuda.current_stream())
            with torch.cuda.stream(side):
                metrics = self._step(buffer, delayed)
            torch.cuda.current_stream().wait_stream(side)
            return metrics
        graph = self._graphs.get(delayed)
        if graph is None:
            # Capturing records the kernels without running them; the replay below runs them.
            graph = torch.cuda.CUDAGraph()
            with torch.cuda.graph(graph):
                self._outputs[delayed] = self._step(buffer, delayed)
            self._graphs[delayed] = graph
        graph.replay()
        # The graph overwrites its outputs at every replay; the caller keeps copies.
        return {name: value.clone() for name, value in self._outputs[delayed].items()}

    def _step(self, buffer, delayed: bool) -> Dict[str, torch.Tensor]:
        agent = self.agent
        batch = buffer.gather(self.indices)
        y = agent.target_q(batch.next_obs, batch.rewards, batch.not_done, noise=self.noise)
        metrics = {'critic_loss': agent.critic_step(batch.obs, batch.actions, y)}
        if delayed:
            metrics['actor_loss'] = agent.actor_step(batch.obs)
            agent.update_targets()
        return metrics
