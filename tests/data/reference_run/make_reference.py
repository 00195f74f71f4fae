"""How td3/ and reinforce/ were made: the loop of commit e64ffdb, before it emitted events
(it took callbacks and wrote the files itself). It does not run against today's loop; the test
that reads the files, tests/unit/test_learning_loop.py, runs the same runs through today's
listeners.

    git archive e64ffdb agent_node/agent_node ctrlz_msgs_py/ctrlz_msgs_py | tar -x -C /tmp/ref
    PYTHONPATH=/tmp/ref/agent_node:/tmp/ref/ctrlz_msgs_py .venv/bin/python \
        tests/data/reference_run/make_reference.py tests/data/reference_run
"""
import os
import sys

import torch

from agent_node.config import TrainerConfig
from agent_node.loop import TrainingLoop

torch.set_num_threads(1)
os.chdir(sys.argv[1])  # output_dir relative: config.json holds it


def run(name, **kw):
    cfg = TrainerConfig(env='InvertedPendulum-v5', seed=3, hidden=(16, 16), reinforce_hidden=(8,),
                        batch_size=16, start_steps=100, train_episodes=3, eval_episodes=2,
                        total_steps=1500, buffer_size=2000, run_id=f'ref-{name}',
                        reevaluate_reverts=True, output_dir=name, **kw)
    box = {}

    def on_eval(cid, returns, blob, step):
        if cid == 2:
            assert box['loop'].request_revert(0)[0]
    loop = TrainingLoop(cfg, on_evaluation=on_eval)
    box['loop'] = loop
    loop.run()
    loop.close()
    print(name, loop.episode, loop.reverts)


run('td3', algo='td3')
run('reinforce', algo='reinforce', lr=0.01)
