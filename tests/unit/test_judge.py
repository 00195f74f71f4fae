"""The pre-registered judgement of preset:=recommended (experiments.judge): the rule on
differences made by hand, and the command on the committed runs."""

import json
from pathlib import Path
import subprocess
import sys

import pytest

from experiments.judge import Collapsing, judge

REPO = Path(__file__).resolve().parents[2]
UP = [float(i) for i in range(1, 11)]          # ten seeds, all above: sign-flip p = 2/1024
MIXED = [5.0, -4.0, 3.0, -6.0, 1.0, -1.5, 2.0, -2.5, 0.5, -0.25]  # level
A_LEVEL = [1.0, -1.0] * 10                     # (a): 20 pairs, level
C_LEVEL = [1.0, -1.0, 0.0] * 10                # (c): 30 pairs, 10 above, 10 below, 10 tied


def d(rec_ip=UP, rec_hopper=UP, collapsed_ip=6, collapsed_hopper=7, baselines=10, paper=MIXED):
    return {'InvertedPendulum-v5': Collapsing(tuple(rec_ip), tuple(paper), collapsed_ip,
                                              baselines),
            'Hopper-v5': Collapsing(tuple(rec_hopper), tuple(paper), collapsed_hopper,
                                    baselines)}


def test_not_worse_and_better_where_both_collapse_makes_it_the_default():
    j = judge(A_LEVEL, C_LEVEL, d())
    assert j.not_worse is True and j.better is True and j.outcome == 'recommended'
    assert j.better_needed == {'Hopper-v5': 'required', 'InvertedPendulum-v5': 'required'}
    holm = [cmp.p_holm for cmp in j.comparisons if cmp.study.startswith('(d)')]
    # Holm over four: the two recommended p-values (2/1024 each) times 4 and 3, step-down.
    assert holm == pytest.approx([4 * 2 / 1024] * 2)
    assert not j.missing


def test_a_lower_complete_comparison_keeps_the_papers_default_even_before_d_is_done():
    j = judge([-x for x in UP] * 2, C_LEVEL, d(rec_ip=UP[:3], rec_hopper=UP[:3], baselines=3))
    assert j.comparisons[0].lower and j.not_worse is False and j.outcome == 'paper'


def test_a_lower_partial_comparison_decides_nothing_yet():
    # Six seeds all below: p = 2/64 < 0.05, but (d) was registered at ten.
    j = judge(A_LEVEL, C_LEVEL, d(rec_ip=[-x for x in UP[:6]], baselines=6))
    assert j.comparisons[3].lower and j.not_worse is None and j.outcome == 'pending'


def test_better_is_required_only_where_five_of_ten_baselines_collapse():
    # InvertedPendulum's rec is level, but only 4 of its 10 baselines collapse: not required.
    j = judge(A_LEVEL, C_LEVEL, d(rec_ip=MIXED, collapsed_ip=4))
    assert j.better_needed['InvertedPendulum-v5'] == 'not required'
    assert j.better_met == {'Hopper-v5': True} and j.outcome == 'recommended'


def test_level_where_collapses_are_required_keeps_the_papers_default():
    j = judge(A_LEVEL, C_LEVEL, d(rec_hopper=MIXED))
    assert j.better_met == {'Hopper-v5': False, 'InvertedPendulum-v5': True}
    assert j.better is False and j.not_worse is True and j.outcome == 'paper'


def test_too_few_collapses_so_far_is_pending_not_not_required():
    j = judge(A_LEVEL, C_LEVEL, d(rec_ip=UP[:4], rec_hopper=UP[:4], collapsed_ip=3,
                                  collapsed_hopper=4, baselines=4, paper=MIXED[:4]))
    assert j.better_needed == {'Hopper-v5': 'pending', 'InvertedPendulum-v5': 'pending'}
    assert j.outcome == 'pending' and len(j.missing) == 4  # both cells in both environments
    # Five collapses already make it required, whatever the other baselines do.
    j = judge(A_LEVEL, C_LEVEL, d(rec_ip=UP[:6], collapsed_ip=5, baselines=6))
    assert j.better_needed['InvertedPendulum-v5'] == 'required'
    assert j.better_met['InvertedPendulum-v5'] is None  # no Holm before the family is whole


def test_c_is_the_pooled_sign_test_with_ties_left_out():
    c = [1.0] * 3 + [-1.0] * 6 + [0.0] * 21
    cmp = judge(A_LEVEL, c, d()).comparisons[1]
    assert (cmp.pairs, cmp.effect) == (30, '3 above, 6 below, 21 tied')
    assert cmp.p == pytest.approx(0.5078125) and not cmp.lower


def _judge_command(*args):
    return subprocess.run([sys.executable, '-m', 'experiments', 'judge', *args],
                          capture_output=True, text=True, timeout=120, cwd=REPO)


def test_the_command_judges_the_committed_runs():
    proc = _judge_command()
    assert proc.returncode == 0, proc.stderr
    # (a) and (c) are complete and committed: their lines are fixed by those runs.
    assert '(a) REINFORCE, InvertedPendulum, 1M steps: 20 of 20 pairs, +69.0, p <0.001' \
        in proc.stdout
    assert '(c) DDPG and TD3, randomized, pooled: 30 of 30 pairs, 3 above, 6 below, 21 tied, ' \
        'p 0.508' in proc.stdout
    assert proc.stdout.count('Outcome: ') == 1
    data = json.loads(_judge_command('--json').stdout)
    assert data['outcome'] in ('recommended', 'paper', 'pending')
    assert [c['pairs'] for c in data['comparisons'][:2]] == [20, 30]


def test_the_command_says_which_study_is_missing(tmp_path):
    proc = _judge_command('--results', str(tmp_path))
    assert proc.returncode == 1 and 'no runs of study (a)' in proc.stdout
