"""Write a whole report folder: data files, figures, gallery pictures and the page."""

from __future__ import annotations

import tempfile
import time
from collections.abc import Callable
from pathlib import Path

from tracker.metrics.hota import ALPHAS
from workbench.report import gallery as gallery_module
from workbench.report import page, plots
from workbench.report.build import (
    ReportData,
    ReportOptions,
    collect,
    merge_partials,
)
from workbench.report.data_files import write_data
from workbench.report.partial import MARGIN_EDGES
from workbench.report.partial_files import gallery_sources


def write_report(options: ReportOptions, out: Path, per_group: int = 8,
                 progress: Callable[..., None] | None = None,
                 partials: Path | None = None) -> tuple[Path, ReportData]:
    """Collect the data and write ``out/index.html`` with everything beside it.

    ``partials``: a folder holding every sequence's partial (:mod:`.partial`, written by the
    batch's tasks or ``--write-partials``) to merge; None: analyse the sequences here, one at
    a time, into a temporary folder. ``progress(stage)`` is called after each step,
    ``progress(stage, total)`` when a stage with ``total`` steps begins. Returns the page's
    path and the data.
    """
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    if partials is not None:
        return _write(merge_partials(options, Path(partials)), out, per_group, progress)
    with tempfile.TemporaryDirectory(prefix="report-partials-") as tmp:
        return _write(collect(options, Path(tmp), progress=progress), out, per_group, progress)


def _write(data: ReportData, out: Path, per_group: int, progress: Callable[..., None] | None
           ) -> tuple[Path, ReportData]:
    options = data.options
    timings = data.timings_s

    start = time.perf_counter()
    figures = {}
    for h in data.histograms:
        figures[f"hist_{h.condition.name}"] = plots.histogram_figure(
            h, out / f"hist_{h.condition.name}.png")
    if data.has_blame:
        counts = data.error_counts.blame_counts(by_code=True)
        if counts:
            figures["blame"] = plots.blame_figure(counts, out / "blame.png")
        figures["oracles"] = plots.oracle_figure(data.oracle_mota, out / "oracles.png")
    for mode, h in data.hota.items():
        figures[f"hota_{mode}"] = plots.hota_figure(h.per_alpha, ALPHAS, mode,
                                                    out / f"hota_{mode}.png")
    if data.decisions is not None:
        d = data.decisions
        figures["margins"] = plots.margin_figure(d.correct_counts, d.wrong_counts,
                                                 MARGIN_EDGES, out / "margins.png")
    timings["plots"] = time.perf_counter() - start

    start = time.perf_counter()
    chosen = gallery_module.choose(data.errors, per_group)
    n_items = sum(len(v) for v in chosen.values())
    if progress is not None and n_items:
        progress("gallery", n_items)
    # Only the chosen rows' sequences, from their partials: at most 5 x per_group of them.
    sources = gallery_sources(data, {str(data.errors.records.sequence[row])
                                     for rows in chosen.values() for row in rows.tolist()})
    items = gallery_module.render(chosen, data.errors, sources, out, images=options.images,
                                  progress=(lambda: progress("gallery")) if progress else None)
    timings["gallery"] = time.perf_counter() - start

    start = time.perf_counter()
    index = out / "index.html"
    index.write_text(page.render_page(data, figures, items))
    timings["page"] = time.perf_counter() - start
    # The data files last: metrics.json carries every stage's timing.
    write_data(data, out)
    return index, data
