"""The report's per-sequence metrics spool (workbench.report.sequence_metrics) and metrics.json
written from it (workbench.report.data_files.write_json): the same bytes as json.dump of the
whole payload, and the page's rows of lowest MOTA."""

from __future__ import annotations

import io
import json
import math
from dataclasses import replace

import numpy as np

from tracker.metrics import MotCounts, clear_mot
from tracker.metrics.hota import ALPHAS, HotaCounts, hota_from_counts
from tracker.metrics.identity import IdentityCounts, identity_from_counts
from workbench.report.data_files import spooled, write_json
from workbench.report.sequence_metrics import SequenceMetrics


def _clear(rng, fp: int, n_gt: int = 50):
    tp, fn = max(n_gt - 5, 0), min(n_gt, 5)
    return clear_mot(MotCounts(tp, 0, fp, 0, fn, 0, 0, 1, n_gt, 10, 2, 1, 0,
                               3, 0, rng.uniform(0.5, 1, tp), rng.uniform(0.5, 1, 10)))


def _hota(rng):
    n = len(ALPHAS)
    tp = rng.uniform(10, 40, n)
    return hota_from_counts(HotaCounts(tp, rng.uniform(0, 9, n), rng.uniform(0, 9, n),
                                       tp * 0.7, tp * 0.8, tp * 0.9, tp * 0.85))


def _world(limit=3):
    """Seven sequences: MOTA falls with their FP count, the second and sixth tied, the fifth
    without GT (the devkit's -inf), the last undefined (NaN); identity for some, HOTA 3D for
    none."""
    rng = np.random.default_rng(0)
    s = SequenceMetrics(page_limit=limit)
    fps = [3, 20, 9, 1, 0, 20, 12]
    for i, fp in enumerate(fps):
        clear = _clear(rng, fp, n_gt=0 if i == 4 else 50)
        if i == 6:
            clear = replace(clear, mota=math.nan)
        identity = identity_from_counts(IdentityCounts(40, 5, fp)) if i % 2 == 0 else None
        s.add(f"seq{i}", clear, {"2d": _hota(rng)}, identity)
    return s


def _filled(payload, s: SequenceMetrics):
    """The payload with the spool's sections parsed in (what metrics.json holds)."""
    if isinstance(payload, dict):
        return {k: _filled(v, s) for k, v in payload.items()}
    if isinstance(payload, list):
        return [_filled(v, s) for v in payload]
    if isinstance(payload, str) and payload.startswith(spooled("")):
        out = io.StringIO()
        s.write_section(out, payload[len(spooled("")):], 1)
        return json.loads(out.getvalue())
    return payload


def test_metrics_json_from_the_spool_is_json_dump_of_the_whole_payload(tmp_path):
    s = _world()
    payload = {"sequences": [f"seq{i}" for i in range(7)], "total": {"mota": 0.5, "a": [1.5, 2]},
               "per_sequence": spooled("clear"),
               "hota": {"2d": {"total": {"curve": [0.1, 0.2]}, "per_sequence": spooled("hota/2d")},
                        "3d": {"total": {}, "per_sequence": spooled("hota/3d")}},
               "identity": {"mode": "2d", "per_sequence": spooled("identity")}, "last": None}
    write_json(payload, s, tmp_path / "metrics.json")
    expected = io.StringIO()
    json.dump(_filled(payload, s), expected, indent=1, allow_nan=False)
    assert (tmp_path / "metrics.json").read_text() == expected.getvalue() + "\n"
    metrics = json.loads((tmp_path / "metrics.json").read_text())
    assert list(metrics["per_sequence"]) == [f"seq{i}" for i in range(7)]
    assert metrics["hota"]["3d"]["per_sequence"] == {}
    assert list(metrics["identity"]["per_sequence"]) == ["seq0", "seq2", "seq4", "seq6"]
    assert metrics["per_sequence"]["seq4"]["mota"] is None          # -inf -> null
    assert metrics["per_sequence"]["seq6"]["mota"] is None          # NaN -> null


def test_the_page_keeps_the_rows_of_lowest_mota():
    s = _world(limit=3)
    assert len(s) == 7 and s.capped
    rows = s.page_rows()
    # No GT (-inf: the lowest), FP 20 (seq1, seq5: tied, in the report's order); NaN not yet.
    assert [r.name for r in rows] == ["seq4", "seq1", "seq5"]
    assert rows[1].clear.fp == 20 and rows[1].identity is None and rows[0].identity is not None
    everything = _world(limit=7).page_rows()
    assert [r.name for r in everything] == [f"seq{i}" for i in range(7)]   # uncapped: in order
    low = [r.name for r in _world(limit=6).page_rows()]
    assert low == ["seq4", "seq1", "seq5", "seq2", "seq0", "seq3"]     # NaN (seq6) after all
