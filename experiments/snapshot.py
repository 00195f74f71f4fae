"""Finished runs copied where git keeps them, so that a long grid resumes on a fresh checkout.

A grid's ``--out`` (``runs/``) is not committed: it holds every log and the supervisor's store.
``python -m experiments snapshot runs/threshold docs/results/threshold/runs`` copies each
*finished* run (one with ``done.json``) without its supervisor store and checkpoint blobs:
``done.json``, ``run.json``, ``config.json``, ``episodes.csv`` and both logs, everything the
report and the resumption read. ``python -m experiments snapshot --restore
docs/results/threshold/runs runs/threshold`` puts them back before ``run`` resumes the grid.
"""

from pathlib import Path
import shutil
from typing import List

#: What a finished run needs, for the report and for resumption.
KEPT = ('done.json', 'run.json', 'config.json', 'episodes.csv', 'trainer.log',
        'supervisor.log')


def finished_runs(root: Path) -> List[Path]:
    """:return: The run directories under ``root`` that have a ``done.json``."""
    return sorted(p.parent for p in Path(root).rglob('done.json'))


def snapshot(src: Path, dst: Path) -> int:
    """
    Copy the finished runs of ``src`` into ``dst`` (same relative layout), files of
    :data:`KEPT` only; runs already there are refreshed.

    :return: How many runs were copied.
    """
    src, dst = Path(src), Path(dst)
    runs = finished_runs(src)
    for run in runs:
        target = dst / run.relative_to(src)
        target.mkdir(parents=True, exist_ok=True)
        for name in KEPT:
            if (run / name).is_file():
                shutil.copy2(run / name, target / name)
    return len(runs)


def restore(src: Path, dst: Path) -> int:
    """Copy a snapshot's runs back into a grid's ``--out`` (existing runs are left alone)."""
    src, dst = Path(src), Path(dst)
    restored = 0
    for run in finished_runs(src):
        target = dst / run.relative_to(src)
        if (target / 'done.json').is_file():
            continue
        if target.exists():  # an unfinished run: the runner would redo it anyway
            shutil.rmtree(target)
        shutil.copytree(run, target)
        restored += 1
    return restored
