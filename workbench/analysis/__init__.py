"""Error analysis as pure data (no rerun, no plotting), shared by the replay and the report.

- :mod:`.run`: one sequence's run: tracks, the tracker's debug records, the evaluation and the
  ground-truth association of the detections (:func:`prepare_run`).
- :mod:`.pipeline`: :func:`analyse_sequence`, the one call that builds a sequence's analysis
  and its one per-event table (:class:`.errors.ErrorTable`).
- :mod:`.errors`: the per-event table, the rule that decides the detection an event is about,
  event matching across runs, ``errors.csv``.
- :mod:`.events`: the error vocabulary (kinds, finer error codes), event ids, running counts.
- :mod:`.decisions`: the tracker's decision on each detection, the detection behind each box.
- :mod:`.explain` (FN, FP) and :mod:`.switches` (IDS, FRAG): why each error happened, as
  columns of the table (over the lookups of :mod:`.run_index`, in the words of :mod:`.words`).
- :mod:`.conditions`, :mod:`.histograms`: the conditions of an error, their bins and tables.
- :mod:`.links`: the candidate links of the final solves as one table, judged against the GT.
- :mod:`.blame`, :mod:`.margins`: oracle re-solves and decision margins.
- :mod:`.detector_records`, :mod:`.detector_tables`, :mod:`.detector_comparison`: how a
  detector behaves against the labels, for any labels and detections (PointRCNN on KITTI and
  the simulated detector alike): what it did per object and detection, the binned tables
  (recall by condition, scores, box errors, false positives), two detectors' tables compared.
"""
