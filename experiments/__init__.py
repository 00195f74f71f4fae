"""The experiment tooling of ctrlz, one job a module; run it as ``python -m experiments`` from
the repository root (it is not installed).

- :mod:`~experiments.launch`: one node launcher (``ros2 run``'s lookup, a ROS domain of its
  own, on the graph, a bounded stop) and the machine-wide pool of domain ids;
- :mod:`~experiments.params`: node parameters as ``ros2 run`` command lines;
- :mod:`~experiments.variants`: the methods a grid compares, by name;
- :mod:`~experiments.grid`: a grid file, checked and expanded into runs;
- :mod:`~experiments.pair`: one run, a trainer and its supervisor, to the end;
- :mod:`~experiments.runs`: a grid's runs, several at a time, resumable;
- :mod:`~experiments.ray_backend`: the same on Ray (``--backend ray``), one task per run;
- :mod:`~experiments.episodes`: a run's episodes.csv and its summary;
- :mod:`~experiments.files`: log tails (shown, never parsed), growing files, atomic JSON;
- :mod:`~experiments.stats`: rliable's statistics; :mod:`~experiments.report`,
  :mod:`~experiments.figures`, :mod:`~experiments.tables`: the report;
  :mod:`~experiments.revert_effect`: what the reverts did, for the report's last tables;
- :mod:`~experiments.live`: the demo's live progress line (episodes.csv, decisions.csv);
- :mod:`~experiments.cli`: the command line.
"""
