"""The Rerun side of the workbench, the only package that imports rerun (the ``viz`` extra).

- :mod:`.cli`: ``python -m workbench.replay``; :mod:`.logger` the per-frame logging;
  :mod:`.error_layer` the error events' rows; :mod:`.rerun_log` one ``log_*`` function per
  modality; :mod:`.blueprint` the default layout; :mod:`.chunks` rows sent as chunks;
  :mod:`.sensors` the sensor prefetcher; :mod:`.recording_file` the file written whole or kept
  as ``.partial.rrd``; :mod:`.viewer` opening it (hints, ``--spawn`` and its jump to the first
  error);
- :mod:`.tags`: annotations in a recording; :mod:`.train_log`: the training observer behind
  ``tracker.train --rrd``;
- :mod:`.catalog`: recordings served to rerun's web viewer through a local Rerun DB, for the
  review page's links.

Colours come from :mod:`workbench.palette` (shared with the report, which never imports rerun).
"""

#: Default LIDAR points per logged scan (a uniform sample): keeps the sample world under 0.8 MB
#: a frame (a full scan is ~120k points, 16 bytes each once coloured). ``--full-density`` or
#: ``--max-points`` override it.
DEFAULT_MAX_POINTS = 40_000
