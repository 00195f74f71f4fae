"""The first updates of a fixed seed reproduce the recorded reference (learning is unchanged).

The numbers below were recorded from the implementation before the performance work (commit
826bc50: one ``nn.Module`` per critic, per-parameter RMSProp/Adam steps, numpy replay gathers):
for a fixed seed and a fixed 256-transition buffer, the TD target ``y`` of each of the first six
updates (its sum and first four values), the critic loss, the actor loss (on delayed steps),
and the actor's action on a fixed observation afterwards. Any faster implementation must draw
the same minibatches and noise and compute the same maths, so it must match them up to float32
rounding of a different summation order.
"""

import copy

import numpy as np
import pytest
import torch

from agent_node.buffer import ReplayBuffer
from agent_node.td3 import TD3, TD3Config

torch.set_num_threads(1)

LOW = np.array([-1.0, 0.0, -2.0], dtype=np.float32)
HIGH = np.array([1.0, 2.0, 2.0], dtype=np.float32)
RTOL, ATOL = 1e-4, 1e-5
ADAM_ACTOR_RTOL = 3e-3

REFERENCE = {
    'td3-rmsprop': {
        'updates': [  # (sum of y, y[:4], critic loss, actor loss or None)
            (8.169261932373047, (0.8786621689796448, -0.5837362408638, 0.022700360044836998, -0.603615939617157),
             2.6173670291900635, None),
            (-19.43857765197754, (0.022119376808404922, 1.3035242557525635, 0.5393378734588623, 0.013044546358287334),
             6.327531814575195, 3.6903109550476074),
            (-21.449981689453125, (0.09506943821907043, 0.9801067113876343, -0.4943663477897644, -0.09439443796873093),
             30.771060943603516, None),
            (-2.8944976329803467, (-0.06052127480506897, -1.5087850093841553, -0.44211679697036743, -0.9948129057884216),
             2.4383113384246826, 0.1972639262676239),
            (1.6166701316833496, (0.521846354007721, -1.825857162475586, 1.5804636478424072, -0.08629941195249557),
             2.2715349197387695, None),
            (15.659743309020996, (-1.4970414638519287, 0.6650130152702332, 0.3518194854259491, 0.3801022469997406),
             1.9288108348846436, -0.3186488449573517),
        ],
        'action_after': (-0.9803913831710815, 0.0014685988426208496, 1.9859532117843628),
    },
    'td3-adam': {
        'updates': [  # (sum of y, y[:4], critic loss, actor loss or None)
            (8.169261932373047, (0.8786621689796448, -0.5837362408638, 0.022700360044836998, -0.603615939617157),
             2.6173670291900635, None),
            (-19.43857765197754, (0.022119376808404922, 1.3035242557525635, 0.5393378734588623, 0.013044546358287334),
             2.4468960762023926, 0.0786660686135292),
            (-20.58892822265625, (0.10106812417507172, 0.9879637360572815, -0.4943663477897644, -0.08642123639583588),
             1.967050552368164, None),
            (-1.9615685939788818, (-0.049884453415870667, -1.5012314319610596, -0.43657976388931274, -0.9783720970153809),
             2.0608627796173096, 0.21548953652381897),
            (2.4485278129577637, (0.529204785823822, -1.825857162475586, 1.6047762632369995, -0.07882977277040482),
             2.1010775566101074, None),
            (16.50130271911621, (-1.487884521484375, 0.6733845472335815, 0.3578082323074341, 0.4044724106788635),
             1.9480828046798706, -0.1447950005531311),
        ],
        'action_after': (-0.4773356318473816, 0.859468400478363, 1.2708760499954224),
    },
    'ddpg-rmsprop': {
        'updates': [  # (sum of y, y[:4], critic loss, actor loss or None)
            (10.200136184692383, (0.883030116558075, -0.5837383270263672, 0.05362967401742935, -0.49788302183151245),
             1.3297631740570068, -1.2660716772079468),
            (-16.783220291137695, (0.06703674793243408, 1.3820021152496338, 0.5638514757156372, 0.013044546358287334),
             4.3536248207092285, 4.414089679718018),
            (-18.864559173583984, (0.1646609753370285, 0.9873876571655273, -0.4943663477897644, -0.07689633965492249),
             13.558485984802246, 0.5049672722816467),
            (0.7221176624298096, (-0.028649743646383286, -1.425500750541687, -0.4248858392238617, -0.9947260022163391),
             1.2234877347946167, 0.35007739067077637),
            (4.823304176330566, (0.5532205700874329, -1.825857162475586, 1.6182798147201538, -0.07448068261146545),
             1.1632776260375977, 0.17809391021728516),
            (18.947315216064453, (-1.4440282583236694, 0.6848810911178589, 0.36148515343666077, 0.38455504179000854),
             1.035646677017212, -0.16996242105960846),
        ],
        'action_after': (-0.9241623282432556, 0.07177531719207764, 1.8413969278335571),
    },
    'ddpg-adam': {
        'updates': [  # (sum of y, y[:4], critic loss, actor loss or None)
            (10.200136184692383, (0.883030116558075, -0.5837383270263672, 0.05362967401742935, -0.49788302183151245),
             1.3297631740570068, -0.13275408744812012),
            (-17.257497787475586, (0.054970838129520416, 1.379725456237793, 0.558615505695343, 0.013044546358287334),
             1.2389360666275024, 0.015853308141231537),
            (-18.324140548706055, (0.16178403794765472, 0.9866845607757568, -0.4943663477897644, -0.07582302391529083),
             1.0029751062393188, 0.1629248857498169),
            (1.3910181522369385, (-0.02492941915988922, -1.4349417686462402, -0.43109649419784546, -0.9676019549369812),
             1.0357319116592407, 0.1524042934179306),
            (5.429351806640625, (0.5591417551040649, -1.825857162475586, 1.6521707773208618, -0.07547736912965775),
             1.0440938472747803, 0.059740304946899414),
            (19.770368576049805, (-1.4317196607589722, 0.6859658360481262, 0.3689146637916565, 0.4195372760295868),
             0.983933687210083, -0.22819656133651733),
        ],
        'action_after': (-0.7991999983787537, 0.9263440370559692, 1.7373820543289185),
    },
}


def fixed_buffer():
    rng = np.random.default_rng(2024)
    buf = ReplayBuffer(11, 3, 1000, np.random.default_rng(7))
    for i in range(256):
        buf.add(rng.normal(size=11), rng.uniform(LOW, HIGH), rng.normal(), rng.normal(size=11),
                terminated=(i % 9 == 0))
    return buf


@pytest.mark.parametrize('name', sorted(REFERENCE))
def test_first_updates_match_the_reference(name):
    algo, optimizer = name.split('-')
    make = TD3Config.td3 if algo == 'td3' else TD3Config.ddpg
    agent = TD3(11, 3, LOW, HIGH, make(optimizer=optimizer), seed=123)  # 400-300, batch 100
    buf = fixed_buffer()
    for expected_sum, expected_head, expected_critic, expected_actor in REFERENCE[name]['updates']:
        # The minibatch and smoothing noise the update is about to draw, and its target.
        replay_state = copy.deepcopy(buf.rng.bit_generator.state)
        noise_state = agent.noise_generator.get_state()
        batch = buf.sample(100)
        y = agent.target_q(batch.next_obs, batch.rewards, batch.not_done)
        buf.rng.bit_generator.state = replay_state
        agent.noise_generator.set_state(noise_state)

        metrics = agent.update(buf)
        assert float(y.sum()) == pytest.approx(expected_sum, rel=RTOL, abs=1e-3)
        assert np.allclose(y[:4, 0].numpy(), expected_head, rtol=RTOL, atol=ATOL)
        assert float(metrics['critic_loss']) == pytest.approx(expected_critic, rel=RTOL)
        if expected_actor is None:
            assert 'actor_loss' not in metrics
        else:
            # The actor loss is a batch mean of -Q with small Q of both signs (cancellation),
            # and Adam's first steps are +-lr whatever the gradient's size, so float rounding
            # of another CPU's kernels moves it: by 3e-5 at update 4 and 2e-4 at update 6 on
            # an AMD EPYC (2026-12-21; the action after six updates by 1e-3) while y and the
            # critic loss held to 1e-4. A wrong minibatch, noise or formula moves it by whole
            # units.
            assert float(metrics['actor_loss']) == pytest.approx(
                expected_actor, rel=ADAM_ACTOR_RTOL if optimizer == 'adam' else RTOL)
    with torch.no_grad():
        action = agent.actor(torch.linspace(-1, 1, 11)[None])[0].numpy()
    assert np.allclose(action, REFERENCE[name]['action_after'],
                       rtol=ADAM_ACTOR_RTOL if optimizer == 'adam' else RTOL, atol=ATOL)
