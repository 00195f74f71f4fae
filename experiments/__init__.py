"""Experiment tooling of ctrlz: the grid runner and report (``runner.py``) and shared helpers
(``common.py``) used by the runner and by ``scripts/demo.py``. Not an installed package: the
scripts put the repository root on ``sys.path``."""
