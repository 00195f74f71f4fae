"""Collapses and recovery (experiments.collapses, study (d)) and when reverts were applied
(experiments.revert_effect.revert_timing), on episodes made by hand."""

import numpy as np

from experiments.collapses import collapses, final_return, floor_for
from experiments.episodes import Episodes
from experiments.revert_effect import revert_timing


def episodes(returns, phases=None, reverted=None, length=10):
    n = len(returns)
    phases = phases or ['train'] * n
    return Episodes(
        env_step=np.arange(1, n + 1, dtype=np.int64) * length,
        episode=np.arange(n, dtype=np.int64), phase=np.asarray(phases, dtype='<U5'),
        return_=np.asarray(returns, float), length=np.full(n, length, dtype=np.int64),
        checkpoint=np.full(n, -1, dtype=np.int64),
        reverted=np.asarray(reverted or [0] * n, dtype=np.int64))


def test_floors_by_environment():
    assert floor_for('InvertedPendulum-v5') == 100.0 and floor_for('Hopper-v5') == 500.0
    assert floor_for('Reacher-v5') is None


def test_a_fall_below_half_the_peak_is_a_collapse_and_a_return_within_ten_percent_recovers():
    # rise to 200, fall to 50, recover to 190 (>= 0.9 * 200)
    ep = episodes([200.0] * 5 + [50.0] * 5 + [190.0] * 5)
    found = collapses(ep, floor=100.0, window=1)
    assert len(found) == 1
    assert found[0].step == 60 and found[0].level == 200.0
    assert found[0].recovered_after == 50  # episode 11 ends at step 110


def test_below_the_floor_nothing_collapses():
    ep = episodes([90.0] * 5 + [10.0] * 5)
    assert collapses(ep, floor=100.0, window=1) == []


def test_a_collapse_open_at_the_end_is_not_recovered_and_the_next_waits_for_recovery():
    ep = episodes([200.0, 20.0, 170.0, 30.0, 40.0])  # 170 < 0.9 * 200: still collapsed
    found = collapses(ep, floor=100.0, window=1)
    assert [(c.step, c.recovered_after) for c in found] == [(20, None)]
    ep = episodes([200.0, 20.0, 180.0, 30.0, 40.0])
    found = collapses(ep, floor=100.0, window=1)
    assert [(c.step, c.recovered_after) for c in found] == [(20, 10), (40, None)]


def test_collapses_read_the_training_curve_only():
    ep = episodes([200.0, 0.0, 200.0], phases=['train', 'eval', 'train'])
    assert collapses(ep, floor=100.0, window=1) == []


def test_the_final_return_is_the_training_mean_over_the_last_steps():
    ep = episodes([1.0, 2.0, 3.0, 4.0], phases=['train', 'train', 'eval', 'train'])
    assert final_return(ep, last_steps=15) == 4.0   # steps 30 (eval) and 40
    assert final_return(ep, last_steps=25) == 3.0   # 20 and 40 (the eval at 30 left out)


def test_a_revert_after_a_training_episode_is_late():
    phases = ['train', 'eval', 'eval', 'train', 'train', 'eval', 'train', 'train']
    reverted = [0, 0, 0, 1, 0, 0, 0, 1]   # one right after an evaluation, one a step late
    t = revert_timing(episodes([1.0] * 8, phases, reverted))
    assert (t.on_time, t.late, t.undetermined) == (1, 1, 0)


def test_a_revert_followed_by_its_re_evaluation_is_on_time():
    phases = ['train', 'eval', 'eval', 'eval', 'train']
    t = revert_timing(episodes([1.0] * 5, phases, [0, 0, 0, 1, 0]))
    assert (t.on_time, t.late) == (1, 0)


def test_rolling_reverts_cannot_be_placed():
    t = revert_timing(episodes([1.0] * 4, reverted=[0, 1, 0, 1]))
    assert (t.on_time, t.late, t.undetermined) == (0, 0, 2)


def test_the_seed_by_seed_table_lists_every_collapse_of_every_run():
    from types import SimpleNamespace

    from experiments.collapse_tables import collapse_by_seed_table

    def run(seed, returns):
        return SimpleNamespace(seed=seed, episodes=episodes(returns, length=1000))

    fell = [200.0] * 40 + [10.0] * 40            # collapses at episode 41, never recovers
    back = [200.0] * 40 + [10.0] * 40 + [200.0] * 40  # and this one recovers
    res = SimpleNamespace(
        envs=['InvertedPendulum-v5', 'Reacher-v5'], algos=['ddpg'],
        variants=['baseline', 'ctrlz-mann_whitney'],
        by_key={('InvertedPendulum-v5', 'ddpg', 'baseline'): [run(0, fell), run(1, back)],
                ('InvertedPendulum-v5', 'ddpg', 'ctrlz-mann_whitney'): [run(0, [200.0] * 80)],
                ('Reacher-v5', 'ddpg', 'baseline'): [run(0, fell)]},
        collapses=lambda r, floor: collapses(r.episodes, floor))  # as Results.collapses
    rows = [line for line in collapse_by_seed_table(res) if line.startswith('| Inv')]
    start = collapses(episodes(fell, length=1000), 100.0)[0].step // 1000
    assert rows[0] == (f'| InvertedPendulum-v5 | ddpg | 0 | 1 ({start}k: not recovered) | '
                       'none |')
    assert rows[1].startswith(f'| InvertedPendulum-v5 | ddpg | 1 | 1 ({start}k: recovered in ')
    assert rows[1].endswith(' | — |')  # seed 1 has no supervised run
    assert len(rows) == 2  # Reacher has no floor: left out


def test_the_family_table_adjusts_every_supervised_cell_by_holm():
    from types import SimpleNamespace

    from experiments.stats import paired_comparison
    from experiments.tables import family_table

    # three cells at sign-flip p = 0.021 and one at 0.002: each below 0.05 alone, but Holm over
    # the four keeps only the last
    weak, strong = [1.0] * 9 + [-1.0], [1.0] * 10
    diffs = {('InvertedPendulum-v5', 'ddpg', 'a'): strong,
             ('InvertedPendulum-v5', 'ddpg', 'b'): weak,
             ('Reacher-v5', 'ddpg', 'a'): weak, ('Reacher-v5', 'ddpg', 'b'): weak}
    fell = SimpleNamespace(seed=0, episodes=episodes([200.0] * 40 + [10.0] * 40, length=1000))
    held = SimpleNamespace(seed=1, episodes=episodes([200.0] * 80, length=1000))
    res = SimpleNamespace(
        envs=['InvertedPendulum-v5', 'Reacher-v5'], algos=['ddpg'], others=['a', 'b'],
        by_key={**{key: [] for key in diffs},
                ('InvertedPendulum-v5', 'ddpg', 'baseline'): [fell, held],
                ('Reacher-v5', 'ddpg', 'baseline'): [fell]},
        paired=lambda env, algo, v: paired_comparison(diffs[(env, algo, v)], 200,
                                                      np.random.default_rng(0)),
        collapses=lambda r, floor: collapses(r.episodes, floor))
    lines = family_table(res)
    assert lines[1].endswith('Holm over all 4')
    rows = {tuple(c.strip() for c in line.split('|')[1:4]): line.split('|')[6:10]
            for line in lines if line.startswith('| ') and 'ddpg' in line}
    p, p_holm, word, collapsed = (c.strip() for c in rows['InvertedPendulum-v5', 'ddpg', 'a'])
    assert (p, p_holm, word, collapsed) == ('0.002', '0.008', 'higher', '1 of 2')
    for key in (('InvertedPendulum-v5', 'ddpg', 'b'), ('Reacher-v5', 'ddpg', 'a')):
        p, p_holm, word, _ = (c.strip() for c in rows[key])
        assert float(p) < 0.05 <= float(p_holm) and word == 'level', key
    assert rows['Reacher-v5', 'ddpg', 'b'][3].strip() == '—'  # Reacher has no floor
