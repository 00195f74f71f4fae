"""``preset:=recommended`` is the configuration that was chosen on the development seeds, and the
confirmation grids run exactly it. The oracle is the committed development runs themselves: each
run's ``config.json`` (the trainer's config in force) and ``run.json`` (what the supervisor was
started with). Pure: no ROS graph."""

from dataclasses import replace
import json
from pathlib import Path

from agent_node.config import TrainerConfig
from ctrlz_ros.core.config import SupervisorConfig
from experiments.grid import load_grid
import pytest

REPO = Path(__file__).resolve().parents[2]
RESULTS = REPO / 'docs' / 'results'

#: The development cell the pre-registration names (docs/results/PREREGISTRATION_recommended.md).
CHOSEN = 'ctrlz-rolling@0.05'
DEV_RUNS = sorted(RESULTS.glob(f'dev_*/runs/*/*/{CHOSEN}/seed*'))

#: What a run sets for itself (its task, budget and files), not part of the configuration.
RUN_KEYS = {'preset', 'env', 'algo', 'seed', 'total_steps', 'lr', 'output_dir',
            'progress_period_s', 'run_id', 'ctrlz', 'perturb_seed', 'wait_for_supervisor_s'}

#: The confirmation grids and the cell each adds.
CONFIRMATION = {'threshold_rec.json': 'ctrlz-rolling:recommended@0.05',
                'randomized_rec.json': 'ctrlz-rolling:recommended@0.05',
                'collapse_rec.json': 'ctrlz-rolling:recommended@0.05',
                'collapse_all.json': 'ctrlz-rolling:recommended@0.05'}


def test_the_development_runs_of_the_chosen_cell_are_committed():
    algos = {run.parts[-3] for run in DEV_RUNS}
    assert algos == {'reinforce', 'ddpg'}, DEV_RUNS


@pytest.mark.parametrize('run_dir', DEV_RUNS, ids=lambda p: str(p.relative_to(RESULTS)))
def test_the_trainer_preset_is_what_the_development_run_ran(run_dir):
    ran = json.loads((run_dir / 'config.json').read_text())['config']
    task = {key: value for key, value in ran.items() if key in RUN_KEYS - {'preset'}}
    preset = json.loads(TrainerConfig.from_dict({'preset': 'recommended', **task})
                        .validate().resolved().to_json())
    differs = {key: (preset[key], ran[key]) for key in ran
               if key not in RUN_KEYS and preset[key] != ran[key]}
    assert differs == {}


@pytest.mark.parametrize('run_dir', DEV_RUNS, ids=lambda p: str(p.relative_to(RESULTS)))
def test_the_supervisor_preset_is_what_the_development_run_ran(run_dir):
    ran = json.loads((run_dir / 'run.json').read_text())['spec']['supervisor']
    preset = SupervisorConfig.from_dict({'preset': 'recommended'}).validate()
    assert replace(SupervisorConfig.from_dict(ran).validate(), preset='recommended') == preset


@pytest.mark.parametrize('grid_file, cell', sorted(CONFIRMATION.items()))
def test_each_confirmation_grid_runs_the_preset_on_both_nodes(grid_file, cell):
    _, runs = load_grid(REPO / 'experiments' / 'grids' / grid_file)
    runs = [run for run in runs if run.variant.name == cell]
    assert runs
    for run in runs:
        assert run.trainer['preset'] == 'recommended' and run.trainer['rolling'] is True
        assert run.supervisor['preset'] == 'recommended'
        assert (run.supervisor['test'], run.supervisor['threshold']) == ('mann_whitney', 0.05)
        assert 0 <= run.seed < 20  # confirmation seeds only, never a development seed
