"""Write a whole report folder: data files, figures, gallery pictures and the page."""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from tracker.metrics.hota import ALPHAS
from workbench.analysis.margins import DECISION_LIMIT
from workbench.report import gallery as gallery_module
from workbench.report import page, plots
from workbench.report.build import ReportData, ReportOptions, blame_counts, collect, write_data


def write_report(options: ReportOptions, out: Path, per_group: int = 8,
                 progress: Callable[..., None] | None = None) -> tuple[Path, ReportData]:
    """Collect the data and write ``out/index.html`` with everything beside it.

    ``progress(stage)`` is called after each step, ``progress(stage, total)`` when a stage with
    ``total`` steps begins. Returns the page's path and the data.
    """
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    data = collect(options, progress=progress)
    timings = data.timings_s

    start = time.perf_counter()
    figures = {}
    for h in data.histograms:
        figures[f"hist_{h.condition.name}"] = plots.histogram_figure(
            h, out / f"hist_{h.condition.name}.png")
    if data.has_blame:
        counts = blame_counts(data.errors, by_code=True)
        if counts:
            figures["blame"] = plots.blame_figure(counts, out / "blame.png")
        figures["oracles"] = plots.oracle_figure(data.oracle_mota, out / "oracles.png")
    for mode, h in data.hota.items():
        figures[f"hota_{mode}"] = plots.hota_figure(h.total.per_alpha, ALPHAS, mode,
                                                    out / f"hota_{mode}.png")
    if data.decisions:
        margin = np.concatenate([d.margin for d in data.decisions])
        correct = np.concatenate([d.correct for d in data.decisions])
        figures["margins"] = plots.margin_figure(margin[correct], margin[~correct],
                                                 DECISION_LIMIT, out / "margins.png")
    timings["plots"] = time.perf_counter() - start

    start = time.perf_counter()
    chosen = gallery_module.choose(data.errors, per_group)
    n_items = sum(len(v) for v in chosen.values())
    if progress is not None and n_items:
        progress("gallery", n_items)
    analyses = {a.run.sequence.name: a for a in data.analyses}
    items = gallery_module.render(chosen, data.errors, analyses, out, images=options.images,
                                  progress=(lambda: progress("gallery")) if progress else None)
    timings["gallery"] = time.perf_counter() - start

    start = time.perf_counter()
    index = out / "index.html"
    index.write_text(page.render_page(data, figures, items))
    timings["page"] = time.perf_counter() - start
    # The data files last: metrics.json carries every stage's timing.
    write_data(data, out)
    return index, data
