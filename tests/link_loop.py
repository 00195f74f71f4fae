"""A user's own loop on a TrainerLink of its own node, for the signal tests:
``python tests/link_loop.py /namespace [own|user]``. ``own``: the link initializes rclpy (as
examples/own_loop.py); ``user``: the script calls ``rclpy.init()`` first, with rclpy's signal
handlers. It ends on KeyboardInterrupt (Ctrl-C, and SIGTERM on a link of its own) with exit 0,
and says how it ended."""
import sys
import time

import numpy as np
import rclpy

from ctrlz_msgs_py.client import TrainerLink


def work(seconds: float) -> None:
    """Busy for about ``seconds``: a stand-in for a loop's computation (CPU, not a wait, so a
    signal arrives while Python runs, as in a real learner)."""
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        sum(range(1000))


namespace, mode = sys.argv[1], sys.argv[2] if len(sys.argv) > 2 else 'own'
if mode == 'user':
    rclpy.init()
link = TrainerLink(namespace, algorithm='toy', audience_grace_s=3600.0)
weights = np.zeros(16, np.float32)
try:
    episode = 0
    while mode == 'own' or rclpy.ok():
        episode += 1
        link.publish_episode_return(float(episode))
        if episode % 50 == 0:
            weights += 1.0
            checkpoint = link.publish_evaluation([1.0, 2.0], {'w': weights}, env_step=episode)
            print(f'checkpoint {checkpoint} published', flush=True)
        link.take_revert()
        work(0.005)  # an episode's worth of work
    print('stopped: the context was shut down', flush=True)
except KeyboardInterrupt:
    print('stopped by KeyboardInterrupt', flush=True)
except Exception:
    if rclpy.ok():  # with rclpy's handlers, a publish can meet the context shut down
        raise
    print('stopped: the context was shut down under a publish', flush=True)
finally:
    work(1.0)  # the loop's own cleanup (saving the model, say) takes a moment
    link.close()
