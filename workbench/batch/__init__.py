"""Batch runs: the project's commands over many sequences at once, ``python -m
workbench.batch``.

- :mod:`.cli`: the command: its options, their checks, the plan they resolve to;
- :mod:`.plan`: the plan (the resolved options) and the tasks it makes;
- :mod:`.run`: one run: the tasks under one progress bar, the serial tail (stitching, the
  results' manifest, the combined metrics, the report), ``summary.json``;
- :mod:`.executors`: this process, a local pool of processes, Ray;
- :mod:`.tasks`: the tasks, plain functions over one sequence.
"""
