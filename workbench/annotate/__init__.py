"""Annotations: failure tags and label corrections in one SQLite store, shown everywhere.

- :mod:`.records`: one annotation as a value, its columns, an export row read into one.
- :mod:`.schema`: the database file: its layout, opening (read-only too), SQLite's errors.
- :mod:`.store`: the queries and writes (stdlib ``sqlite3``, WAL).
- :mod:`.references`: what an annotation refers to must exist in the data (checked first).
- :mod:`.corrections`: label corrections and the corrected label_02 export.
- :mod:`.exchange`: the csv / json exports and importing them.
- :mod:`.auto`: automatic tags of a run's error events from their conditions.
- :mod:`.cli` (the options) and :mod:`.commands` (the subcommands): ``python -m
  workbench.annotate``; :mod:`.terminal`: stored text made safe to print.
- The review page (``python -m workbench.review``, the local review page over a report, its
  viewer links) is its own package, :mod:`workbench.review`, over this one and the replay.
- :mod:`.summary`: tags per error event for the report. The annotations in a replay recording
  are :mod:`workbench.replay.tags` (all Rerun code is in :mod:`workbench.replay`).
"""
