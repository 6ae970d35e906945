"""The report page's analysis sections: error histograms, blame with the oracle runs, the
matching table, decision margins (HTML strings from :class:`~workbench.report.build.ReportData`).

Error counts are by the finer error code (FP, MISS, DROP, FN, IDS, FRAG:
:data:`workbench.analysis.events.ERROR_CODES`; MISS + DROP + FN are the devkit's FN), and every
count links to exactly its rows of the error table (bin or failure mode *and* error code); a
blame cell also links to the recording at its first event's frame (``\u25b6 FRAME``, served by
``python -m workbench.review``).
"""

from __future__ import annotations

import numpy as np

from workbench.analysis.blame import FAILURE_MODES, ORACLE_RUNS, PART_NAMES, SOURCES
from workbench.analysis.events import ERROR_CODES, ERROR_NAMES
from workbench.analysis.margins import DECISION_LIMIT
from workbench.report.build import ReportData
from workbench.report.gallery import GROUPS
from workbench.report.html import (
    cell,
    e,
    event_link,
    event_viewer_link,
    filter_link,
    margin_text,
)
from workbench.report.listing import TOP_DECISIONS


def code_header() -> str:
    """The error-code columns' headers, each with its meaning as a tooltip."""
    return "".join(f'<th title="{e(ERROR_NAMES[c])}">{c}</th>' for c in ERROR_CODES)


def histograms(data: ReportData, figures: dict[str, str]) -> str:
    out = ['<p class="note">Bars: share of the detections per bin; line: link error rate '
           "(wrongly decided candidate links, log scale); lower panel: errors per bin. MISS, "
           "DROP and FN split the devkit's FN (the detector missed the object; a detection "
           "existed and the tracker dropped it; its detection was tracked and the track "
           "matched elsewhere). Every count links to its rows of the error table (and "
           "errors.csv, columns bin_&lt;condition&gt; and error).</p><div class=grid>"]
    for h in data.histograms:
        c = h.condition
        rows = []
        for b, label in enumerate(c.labels):
            rate = h.link_error_rate[b]
            cells = [f'<td class="l">{e(label)}</td><td>{h.detections[b]}</td>',
                     f"<td>{'n/a' if np.isnan(rate) else f'{100 * rate:.2f}'}</td>"]
            for code in ERROR_CODES:
                n = int(h.codes[code][b]) if h.codes else 0
                cells.append("<td>" + (filter_link(n, f"data-bin-{c.name}", label,
                                                   f"{c.label} = {label}, {code}", "data-error",
                                                   code) if n else "0") + "</td>")
            rows.append(f"<tr>{''.join(cells)}</tr>")
        img = figures.get(f"hist_{c.name}")
        out.append(f'<div class="hist" id="hist-{c.name}"><h3>{e(c.label)}</h3>'
                   + (f'<img src="{e(img)}" alt="{e(c.label)} histogram">' if img else "")
                   + f'<table><tr><th class="l">bin</th><th>detections</th>'
                   f"<th>link err %</th>{code_header()}</tr>{''.join(rows)}</table></div>")
    out.append("</div>")
    return "\n".join(out)


def blame(data: ReportData, figures: dict[str, str]) -> str:
    if not data.has_blame:
        reason = ("saved results have no window records to re-solve" if data.options.results
                  else "blame was not computed (--no-blame)" if not data.options.blame
                  else "no labels")
        return f'<p class="note">No blame: {e(reason)}.</p>'
    # Counts of every row (data.error_counts); the links open the first of each cell's events,
    # which the listing keeps (workbench/report/listing.py).
    errors = data.errors
    counts = data.error_counts
    boxes = data.listed_boxes
    rows = []
    for mode in FAILURE_MODES:
        if mode not in counts.blame:
            continue
        of_mode = errors.blame == mode
        cells = "".join("<td>" + (filter_link(n, "data-blame", mode, f"blame {mode}, {code}",
                                              "data-error", code) + " " + _first_event_link(
                                                  errors, of_mode & (errors.error == code),
                                                  boxes)
                                  if n else "0") + "</td>"
                        for code in ERROR_CODES for n in [counts.blame[mode][code]])
        rows.append(f'<tr><td class="l">{filter_link(mode, "data-blame", mode, "blame " + mode)}'
                    f"</td>{cells}<td>{sum(counts.blame[mode].values())}</td></tr>")
    # By condition: failure mode x gallery group.
    group_head = "".join(f"<th>{g}</th>" for g in GROUPS)
    group_rows = []
    for mode in FAILURE_MODES:
        if mode not in counts.blame_groups:
            continue
        cells = "".join(f"<td>{counts.blame_groups[mode][g]}</td>" for g in GROUPS)
        group_rows.append(f'<tr><td class="l">{e(mode)}</td>{cells}</tr>')
    imgs = "".join(f'<img src="{e(figures[k])}" alt="{k}">' for k in ("blame", "oracles")
                   if k in figures)
    return (f'<div class=grid><table><tr><th class="l">failure mode</th>{code_header()}'
            f"<th>all</th></tr>{''.join(rows)}</table><table><tr><th class=l>failure mode</th>"
            f"{group_head}</tr>{''.join(group_rows)}</table>{oracle_table(data)}</div>"
            f"<div class=grid>{imgs}</div>")


def _first_event_link(errors, rows: np.ndarray, boxes: np.ndarray) -> str:
    """A viewer link (:func:`workbench.report.html.event_viewer_link`) to the first of
    ``rows``'s events (the cell's count filters them all)."""
    i = int(np.flatnonzero(rows)[0])
    return event_viewer_link(errors, i, boxes, f"\u25b6 {int(errors.records.frame[i])}")


def oracle_table(data: ReportData) -> str:
    """Each oracle run's MOTA and where its errors come from, then what the numbers mean and
    which combinations score below a single oracle, and why."""
    def parts(name: str) -> str:
        if name not in ORACLE_RUNS:
            return "the run itself"
        return ", ".join(PART_NAMES[p] for p in ORACLE_RUNS[name])

    source_head = "".join(f'<th title="{e(SOURCES[k])}">{e(k)}</th>' for k in SOURCES)
    runs = "".join(
        f'<tr><td class="l">{e(name)}</td><td class="l">{e(parts(name))}</td>'
        f"<td>{cell(v, 'pct')}</td>"
        + "".join(f"<td>{data.oracle_sources.get(name, {}).get(k, '')}</td>" for k in SOURCES)
        + "</tr>" for name, v in data.oracle_mota.items())
    check = ("the re-solve with the model's own costs reproduces the run's tracks"
             if data.baseline_reproduced else
             "WARNING: the re-solve with the model's own costs did not reproduce the run")
    notes = "".join(f'<p class="note oracle-note">{e(n)}</p>' for n in data.oracle_notes)
    return (f'<div><table><tr><th class="l">oracle run</th><th class="l">ground truth for'
            f"</th><th>MOTA %</th>{source_head}</tr>{runs}</table>"
            f'<p class="note">Each window re-solved with ground-truth costs for one part at a '
            f"time (workbench/analysis/blame.py); an error is blamed on the part whose oracle "
            f"removes it. An oracle's MOTA is what the tracker scores with that part perfect "
            f"and post-processing as it is: an estimate of what improving the part gives, not "
            f"a bound (fp_made_box: FP on boxes post-processing made; fp_duplicate: FP on a "
            f"detection of an object another track has); {e(check)}.</p>{notes}</div>")


def matching(data: ReportData) -> str:
    m = data.matching
    if m is None:
        return '<p class="note">No matching table (no labels).</p>'
    notes = "".join(f'<p class="note">{e(n)}.</p>' for n in m.notes)
    if not m.table:
        return notes
    c = m.counts
    def spread(r) -> str:
        low, high = r.threshold_spread
        return f"{low:.3g} .. {high:.3g}" if low == low else ""

    rows = "".join(f'<tr><td class="l">{e(name)}</td><td>{cell(r.error_rate, "pct")}</td>'
                   f'<td>{cell(r.positive_error_rate, "pct")}</td>'
                   f'<td>{cell(r.negative_error_rate, "pct")}</td><td>{r.errors}</td>'
                   f'<td>{cell(r.pooled_error_rate, "pct")}</td><td>{e(spread(r))}</td></tr>'
                   for name, r in m.table.items())
    return (f"<p>{c['pairs']} candidate pairs ({c['positives']} of one object, "
            f"{c['negatives']} of two) between the {c['true_detections']} true detections of "
            f"{c['sequences']} sequences, consecutive frames, the run's gate "
            f"(tracker/learn/matching.py); the match net scores them on the velocities the "
            f"tracker's first pass gave each detection, as the LP's links see them; each "
            f"method's threshold is the one best on the "
            f"other sequences; <i>one threshold %</i> is the error of a single threshold for "
            f"all pairs (the ranking alone), and a method whose best threshold moves between "
            f"sequences (the last column, in its own units) loses there.</p><table><tr>"
            f"<th class=l>method</th><th>error %</th><th>on same-object pairs %</th>"
            f"<th>on other pairs %</th><th>errors</th><th>one threshold %</th>"
            f"<th>best threshold per sequence</th></tr>{rows}</table>{notes}")


def decisions(data: ReportData, figures: dict[str, str]) -> str:
    if data.decisions is None:
        return '<p class="note">No decision margins (no window records).</p>'
    errors = data.errors
    order = np.argsort(np.where(np.isnan(errors.margin), np.inf, errors.margin), kind="stable")
    order = [i for i in order if np.isfinite(errors.margin[i])][:TOP_DECISIONS]
    boxes = data.listed_boxes
    err_rows = "".join(
        f'<tr class="decision" data-event-id="{e(errors.event_id[i])}" '
        f'data-seq="{e(errors.records.sequence[i])}" data-frame="{int(errors.records.frame[i])}">'
        f'<td class="l">{event_link(str(errors.event_id[i]))}</td>'
        f"<td class=l>{e(errors.decision[i])}</td><td>{margin_text(errors.margin[i])}</td>"
        f"<td>{margin_text(abs(errors.reduced_cost[i]))}</td>"
        f"<td class=l>{e(errors.blame[i])} "
        f"{event_viewer_link(errors, i, boxes)}</td></tr>"
        for i in order)
    f = data.decisions.fragile

    def ends(j: int) -> str:
        text = f"det {int(f.src[j])} (gt {int(f.src_gt[j])})"
        if f.kind[j] == "link":
            text += f" &rarr; det {int(f.dst[j])} (gt {int(f.dst_gt[j])})"
        return text

    frag_rows = "".join(
        f'<tr><td class="l">{e(f.sequence[j])}</td><td>{int(f.frame[j])}</td>'
        f'<td class="l">{e(f.kind[j])} {"chosen" if f.chosen[j] else "rejected"}</td>'
        f"<td class=l>{ends(j)}</td><td>{float(f.margin[j]):.3f}</td>"
        f"<td>{abs(float(f.reduced_cost[j])):.3f}</td></tr>"
        for j in range(min(len(f), TOP_DECISIONS)))
    n_total = data.decisions.count
    img = figures.get("margins")
    return (f"<p>{n_total} detection and link decisions; flip margin = how far a decision's "
            f"cost must move before it flips (exact, from the residual network), next to the "
            f"LP reduced cost, its lower bound (workbench/analysis/margins.py).</p>"
            f"<div class=grid><div><h3>Errors closest to being right</h3><table><tr>"
            f'<th class="l">event</th><th class="l">decision</th><th>margin</th><th>|reduced '
            f'cost|</th><th class="l">blame</th></tr>{err_rows}</table></div>'
            f"<div><h3>Correct but fragile decisions</h3><table><tr><th class=l>seq</th>"
            f"<th>frame</th><th class=l>decision</th><th class=l>detection(s)</th><th>margin"
            f"</th><th>|reduced cost|</th></tr>{frag_rows}</table><p class=note>margins "
            f"searched up to {DECISION_LIMIT:g} above the reduced cost</p></div>"
            + (f'<img src="{e(img)}" alt="margin distribution">' if img else "") + "</div>")
