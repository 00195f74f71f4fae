"""The pre-registered judgement of preset:=recommended (experiments.judge): the rule on
differences made by hand, and the command on the committed runs."""

import json
import re
from pathlib import Path
import subprocess
import sys

import pytest

from hypothesis import given, settings, strategies as st

from experiments.judge import Collapsing, best_case_p, judge
from experiments.stats import sign_flip_test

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
    # Six seeds all below: p = 2/64 < 0.05, but (d) was registered at ten (3 of 6 baselines
    # collapsing, so "better" is not yet required there).
    j = judge(A_LEVEL, C_LEVEL, d(rec_ip=[-x for x in UP[:6]], collapsed_ip=3, baselines=6))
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
    # (d) Hopper seed 6 (-138.4) put "better" there out of reach of any later seed.
    assert re.search(r'\(d\) Hopper-v5: \d+ of \d+ baselines collapse .*: required, and out of '
                     r'reach', proc.stdout) or '(d) DDPG, Hopper-v5, 300k steps: 10 of 10' \
        in proc.stdout
    assert "Outcome: the default stays the paper's" in proc.stdout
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


def test_better_out_of_reach_decides_for_the_paper_before_d_is_whole():
    # Seven Hopper pairs with one far below: even three more far above cannot bring p below
    # 0.05, and five collapsing baselines already require "better" there.
    hopper = [0.0, 48.9, 120.4, 32.2, 0.0, 7.5, -138.4]
    j = judge(A_LEVEL, C_LEVEL, d(rec_ip=UP[:7], rec_hopper=hopper, collapsed_ip=6,
                                  collapsed_hopper=5, baselines=7, paper=MIXED[:7]))
    cmp = next(c for c in j.comparisons if c.study.startswith('(d)') and 'Hopper' in c.study)
    # The five non-zero differences and three far above: 2/8 of the assignments of the three
    # times the share (11 of 32) of the five's assignments whose sum is at least theirs.
    assert cmp.p_best == pytest.approx(2 / 8 * 11 / 32)
    assert j.better_met == {'Hopper-v5': False, 'InvertedPendulum-v5': None}
    assert j.better is False and j.outcome == 'paper' and j.missing
    # Where the best case still reaches 0.05, nothing is decided yet.
    ip = next(c for c in j.comparisons if c.study.startswith('(d)') and 'Inverted' in c.study)
    assert ip.p_best == pytest.approx(2 / 1024)


@settings(max_examples=60, deadline=None, derandomize=True)
@given(st.lists(st.floats(-100, 100, allow_nan=False), min_size=1, max_size=9),
       st.lists(st.floats(0.01, 1e4, allow_nan=False), min_size=9, max_size=9))
def test_the_best_case_is_no_larger_than_any_completion_above(diffs, above):
    # Missing pairs above their baselines, by any amounts, never give a smaller p to a mean
    # above the baseline (the direction "better" needs: the test is two-sided).
    fill = above[:10 - len(diffs)]
    if sum(diffs + fill) > 0:
        assert best_case_p(diffs, 10) <= sign_flip_test(diffs + fill) + 1e-12
    assert best_case_p(diffs + fill, 10) == sign_flip_test(diffs + fill)  # none missing
