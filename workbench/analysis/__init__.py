"""Error analysis as pure data (no rerun, no plotting), shared by the replay and the report.

- :mod:`.run`: one sequence's run: tracks, the tracker's debug records, the evaluation and the
  ground-truth association of the detections (:func:`prepare_run`).
- :mod:`.conditions`: the conditions of an error (occlusion, truncation, distance, brightness),
  their bins and histograms.
- :mod:`.links`: the candidate links of the final solves as one table, judged against the GT.
- :mod:`.events`: error events in words and running counts.
- :mod:`.explain`: one causal explanation per error event (why it happened: the detection,
  the tracker's decision, the causing link), for the replay and the report.
- :mod:`.detector_stats`: how a detector behaves against the labels (recall by condition,
  scores, box errors, false positives), for any labels and detections: PointRCNN on KITTI and
  the simulated detector alike.
"""
