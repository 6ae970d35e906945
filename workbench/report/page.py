"""index.html: one self-contained page (inline CSS and script, local PNGs, no network).

The data attributes every error element carries are the contract with the review page
(:mod:`workbench.report`'s docstring). Text goes through :func:`html.escape`.
"""

from __future__ import annotations

import re
import shlex

import numpy as np

from workbench.analysis.events import ERROR_CODES, describe_event
from workbench.analysis.histograms import CONDITIONS
from workbench.report import listing, sections
from workbench.report.build import ReportData
from workbench.report.gallery import GROUPS, GalleryItem
from workbench.report.html import (
    SCRIPT,
    cell,
    colour_css,
    e,
    event_link,
    event_viewer_link,
    filter_link,
    legend_html,
    margin_text,
)
from workbench.report.sequence_metrics import SequenceRow

CLEAR_COLUMNS = (("MOTA", "mota", "pct"), ("MOTP", "motp", "pct"), ("MODA", "moda", "pct"),
                 ("Prec", "precision", "pct"), ("Rec", "recall", "pct"), ("TP", "tp", "int"),
                 ("FP", "fp", "int"), ("FN", "fn", "int"), ("IDS", "ids", "int"),
                 ("FRAG", "frag", "int"), ("MT", "n_mt", "int"), ("PT", "n_pt", "int"),
                 ("ML", "n_ml", "int"))
HOTA_COLUMNS = ("hota", "deta", "assa", "loca", "detre", "detpr", "assre", "asspr", "owta")
HOTA_NAMES = {"hota": "HOTA", "deta": "DetA", "assa": "AssA", "loca": "LocA", "detre": "DetRe",
              "detpr": "DetPr", "assre": "AssRe", "asspr": "AssPr", "owta": "OWTA"}

_STYLE = """
body{font:14px/1.45 system-ui,-apple-system,Segoe UI,Roboto,sans-serif;margin:0;color:#222}
header{background:#263238;color:#eee;padding:14px 24px}header h1{margin:0 0 4px;font-size:20px}
header code{color:#fff}nav{position:sticky;top:0;background:#eceff1;padding:6px 24px;
border-bottom:1px solid #cfd8dc;z-index:2}nav a{margin-right:14px;color:#1565c0}
main{padding:8px 24px 40px}section{margin:22px 0}h2{border-bottom:2px solid #cfd8dc;
padding-bottom:3px}table{border-collapse:collapse;margin:8px 0;font-size:13px}
th,td{border:1px solid #cfd8dc;padding:3px 7px;text-align:right}th{background:#eceff1}
td.l,th.l{text-align:left}tr.total td{font-weight:600;background:#fafafa}
.note{color:#555;font-style:italic}.grid{display:flex;flex-wrap:wrap;gap:14px}
.hist{border:1px solid #cfd8dc;padding:6px;background:#fff}.hist img{max-width:640px}
figure.item{margin:0;width:330px;border:1px solid #cfd8dc;padding:6px;background:#fafafa}
figure.item img{max-width:318px;max-height:220px;display:block;margin:auto}
figure.item figcaption{font-size:12px}code.cmd{display:block;font-size:11px;
background:#263238;color:#e0f2f1;padding:3px 5px;margin-top:3px;white-space:pre-wrap;
word-break:break-all}a.filter{cursor:pointer;color:#1565c0;text-decoration:underline}
#filter-banner{background:#fff3e0;padding:4px 8px;margin:6px 0;display:none}
a.viewer{color:#1565c0;white-space:nowrap}
"""

def replay_commands(data: ReportData, sequence: str, frame: int, num_frames: int) -> str:
    """The commands that open the recording around ``frame``."""
    o = data.options
    lo, hi = max(0, frame - 10), min(num_frames, frame + 11)
    parts = ["python", "-m", "workbench.replay", "--seq", sequence, "--frames", f"{lo}:{hi}"]
    if not o.root_is_default:
        parts += ["--data", str(o.root)]
    if o.dets is not None and not o.root_is_default:
        parts += ["--dets", str(o.dets)]
    if o.cls != "Car":
        parts += ["--cls", o.cls]
    if o.results is not None:
        parts += ["--results", str(o.results)]
    if o.model is not None:
        parts += ["--model", str(o.model)]
    return f"{shlex.join(parts)}\nrerun recordings/{sequence}.rrd"


# ------------------------------------------------------------------------------ sections
def _summary(data: ReportData) -> str:
    o = data.options
    t = data.total
    lines = [f"<p>{len(o.seqs)} sequence(s) of <code>{e(o.root)}</code>, class {e(o.cls)}, "
             f"CLEAR MOT and errors in <b>{e(o.mode.upper())}</b>"
             + (f" (IoU &ge; {data.config.threshold:g})" if data.config else "")
             + (f", saved results <code>{e(o.results)}</code>" if o.results else
                ", tracked here with the model's settings") + ".</p>"]
    if t is not None:
        h2 = data.hota.get("2d")
        h3 = data.hota.get("3d")
        lines.append(f"<p><b>MOTA {cell(t.mota, 'pct')} %</b>, MOTP {cell(t.motp, 'pct')} %, "
                     f"FP {t.fp}, FN {t.fn}, IDS {t.ids}, FRAG {t.frag}"
                     + (f"; HOTA 2D {cell(h2.hota, 'pct')} %" if h2 else "")
                     + (f", HOTA 3D {cell(h3.hota, 'pct')} %" if h3 else "") + ".</p>")
    else:
        lines.append('<p class="note">No labels of the class: no metrics, no errors.</p>')
    for model in data.models:                # which model ran, why, and whether it fits
        check = model["domain_check"] or {}
        lines.append(f"<p>{e(model['model_choice'] or 'saved results')}</p>"
                     + (f'<p><b>{e(check["warning"])}</b></p>' if check.get("warning")
                        else ""))
    errors = data.errors
    boxes = data.listed_boxes
    firsts = []
    for code in ERROR_CODES:
        rows = np.flatnonzero(errors.error == code)
        if len(rows):
            i = int(rows[0])
            seq, frame = str(errors.records.sequence[i]), int(errors.records.frame[i])
            firsts.append(f'<span class="code-{code}">{code}</span> {e(seq)} '
                          f"{event_viewer_link(errors, i, boxes, f'frame {frame}')}")
    if firsts:
        lines.append(f"<p>First of each error kind (opens the viewer there, paused): "
                     f"{' &middot; '.join(firsts)}.</p>")
    lines.append(legend_html())
    missing = data.missing_sensors
    if missing:
        lines.append(f'<p class="note">Missing in the data: {e(", ".join(missing))} (no '
                     f'image crops or lighting without images: BEV sketches instead).</p>')
    return "\n".join(lines)


def listed_sequences(data: ReportData, order_words: str = "lowest first"
                     ) -> tuple[list[SequenceRow], str]:
    """The rows the per-sequence tables show, and a note (``order_words`` in it): every
    sequence in the report's order, or of more than the page's limit
    (:data:`~workbench.report.sequence_metrics.PAGE_SEQUENCES`), those with the lowest MOTA (a
    fleet's page lists where to look first; ties and undefined MOTA in the report's order,
    undefined last)."""
    s = data.sequences
    rows = s.page_rows()
    if not s.capped:
        return rows, ""
    which = "sequence" if len(rows) == 1 else f"{len(rows)} sequences"
    return rows, (f'<p class="note">The {which} of lowest MOTA of {len(s):,}, {order_words}; '
                  f"metrics.json lists every one.</p>")


def _clear_table(data: ReportData) -> str:
    head = "".join(f"<th>{name}{' %' if fmt == 'pct' else ''}</th>"
                   for name, _, fmt in CLEAR_COLUMNS)
    rows = []
    listed, note = listed_sequences(data)
    items = [(r.name, r.clear, r.identity) for r in listed]
    if data.total is not None:
        items.append(("TOTAL", data.total, data.identity))
    with_identity = data.identity is not None
    if with_identity:
        head += "".join(f"<th>{name} %</th>" for name in ("IDF1", "IDP", "IDR"))
    for name, m, i in items:
        cells = "".join(f"<td>{cell(getattr(m, f), fmt)}</td>" for _, f, fmt in CLEAR_COLUMNS)
        if with_identity:
            cells += "".join(f"<td>{cell(v, 'pct')}</td>" for v in (i.idf1, i.idp, i.idr))
        rows.append(f'<tr{" class=total" if name == "TOTAL" else ""}><td class="l">{e(name)}'
                    f"</td>{cells}</tr>")
    return (f'{note}<table><tr><th class="l">sequence</th>{head}</tr>{"".join(rows)}</table>'
            '<p class="note">Devkit semantics (shared/notes/kitti-eval.md); MT/PT/ML are '
            "trajectory counts; totals are sums of counts, not averages. IDF1, IDP, IDR: "
            "identity precision and recall of the best one-to-one track matching, as "
            "TrackEval's Identity metric (tracker/metrics/identity.py), on the boxes the "
            "devkit's rules score.</p>")


def _hota_tables(data: ReportData, figures: dict[str, str]) -> str:
    if not data.hota:
        return '<p class="note">No HOTA without labels.</p>'
    out = []
    head = "".join(f"<th>{HOTA_NAMES[c]} %</th>" for c in HOTA_COLUMNS)
    listed, note = listed_sequences(data, "as in the CLEAR MOT table")
    if note:
        out.append(note)
    for mode, total in data.hota.items():
        rows = []
        for name, m in [*((r.name, r.hota[mode]) for r in listed if mode in r.hota),
                        ("TOTAL", total)]:
            d = m.as_dict()
            cells = "".join(f"<td>{cell(d[c], 'pct')}</td>" for c in HOTA_COLUMNS)
            rows.append(f'<tr{" class=total" if name == "TOTAL" else ""}><td class="l">'
                        f"{e(name)}</td>{cells}</tr>")
        img = figures.get(f"hota_{mode}")
        out.append(f"<h3>HOTA in {mode.upper()} ({'image-box IoU' if mode == '2d' else '3D IoU'}"
                   f")</h3><div class=grid><table><tr><th class=l>sequence</th>{head}</tr>"
                   f"{''.join(rows)}</table>"
                   + (f'<img src="{e(img)}" alt="HOTA {mode} against alpha">' if img else "")
                   + "</div>")
    out.append('<p class="note">HOTA, DetA, AssA, LocA: means over alpha = 0.05 ... 0.95 '
               "(tracker/metrics/hota.py); the GT and results scored are those the devkit's "
               "rules do not ignore.</p>")
    return "\n".join(out)


def _describe(data: ReportData, i: int) -> str:
    r = data.errors.records
    return describe_event(str(r.kind[i]), int(r.gt_id[i]), int(r.track_id[i]),
                          int(r.previous_track_id[i]))


def _conditions_text(data: ReportData, i: int) -> str:
    v = data.errors.conditions.values
    parts = []
    for c in CONDITIONS:
        x = float(v[c.name][i])
        if np.isnan(x) or (c.name in ("occlusion", "truncation") and x < 0):
            continue
        parts.append(f"{c.name} {x:.3g}")
    return ", ".join(parts)


def _decision_text(data: ReportData, i: int) -> str:
    """Which decision the margin is of, or why there is none."""
    e = data.errors
    if e.decision[i]:
        return f"decision {e.decision[i]}"
    if e.detection[i] < 0:
        return "no detection" if e.records.kind[i] == "FN" else "box made by post-processing"
    return "no decision"


def _gallery(data: ReportData, items: list[GalleryItem], row_of_event: dict[str, int]) -> str:
    if not items:
        return '<p class="note">No errors to show.</p>'
    frames = data.num_frames
    boxes = data.listed_boxes
    out = []
    for group in GROUPS:
        chosen = [it for it in items if it.group == group]
        if not chosen:
            continue
        figs = []
        for it in chosen:
            i = it.row
            r = data.errors.records
            seq, frame, eid = str(r.sequence[i]), int(r.frame[i]), str(data.errors.event_id[i])
            kind, code = str(r.kind[i]), str(data.errors.error[i])
            blame = data.errors.blame[i] or "n/a"
            figs.append(
                f'<figure class="item" data-event-id="{e(eid)}" data-seq="{e(seq)}" '
                f'data-frame="{frame}" data-kind="{e(kind)}"><img src="{e(it.image)}" '
                f'alt="{e(eid)} ({it.kind_of_picture})"><figcaption><b class="code-{code}">'
                f"{e(_describe(data, i))}</b> &middot; seq {e(seq)} frame {frame} &middot; "
                f"{event_viewer_link(data.errors, i, boxes)}<br>"
                f"{e(data.errors.line[i])}<br>"
                f"{e(_conditions_text(data, i))}<br>blame <b>{e(blame)}</b>, margin "
                f"{margin_text(data.errors.margin[i])} ({e(_decision_text(data, i))}) &middot; "
                f"{event_link(eid, f'errors.csv row {row_of_event[eid]}')}"
                f'<code class="cmd">{e(replay_commands(data, seq, frame, frames[seq]))}</code>'
                f"</figcaption></figure>")
        out.append(f"<h3>{e(group)} ({len(chosen)})</h3><div class=grid>{''.join(figs)}</div>")
    kinds = {it.kind_of_picture for it in items}
    note = ("image crops: GT white, tracks coloured by id, the error thick" if "crop" in kinds
            else "") + ("; " if len(kinds) == 2 else "") + \
        ("bird's-eye sketches (no images): GT white outlines, detections grey, tracks filled "
         "with their last 10 frames as trails, the error thick" if "bev" in kinds else "")
    return f'<p class="note">{e(note)}.</p>' + "\n".join(out)


def _comparison(data: ReportData, row_of_event: dict[str, int]) -> str:
    c = data.comparison
    if c is None:
        return ""
    rows = "".join(f'<tr><td class="l">{e(k)}</td><td>{a:.4g}</td><td>{b:.4g}</td>'
                   f"<td>{a - b:+.4g}</td></tr>" for k, (a, b) in c.deltas.items())
    intro = "".join(f"<li>{event_link(str(eid))}</li>" for eid in c.introduced[:50])
    fixed = "".join(f"<li>{e(r['event_id'])}</li>" for r in c.fixed[:50])
    verdict = "no change" if not c.changed else \
        f"{len(c.fixed)} error(s) fixed, {len(c.introduced)} introduced"
    return (f"<p>This run against <code>{e(c.other)}</code>: <b>{e(verdict)}</b> (events "
            f"matched by sequence, frame, kind and GT id; false positives by box overlap).</p>"
            f'<table><tr><th class="l">metric</th><th>this run</th><th>other</th><th>delta'
            f"</th></tr>{rows}</table><div class=grid><div><h3>Introduced here "
            f"({len(c.introduced)})</h3><ul>{intro}</ul></div><div><h3>Fixed here "
            f"({len(c.fixed)})</h3><ul>{fixed}</ul></div></div>")


def _tag_attr(tag: str) -> str:
    """The data attribute marking an error row with a tag (tag names may hold any text)."""
    return "data-tag-" + re.sub(r"[^a-z0-9-]", "-", tag.lower())


def _row_tags(data: ReportData, event_id: str) -> tuple[str, str]:
    """(attributes, text) of one error row's tags, e.g. ``occlusion (human)``."""
    items = data.tags.get(event_id, [])
    names = sorted({t.tag for t in items})
    attrs = "".join(f' {_tag_attr(n)}="1"' for n in names)
    text = ", ".join(f"{n} ({'/'.join(sorted({t.source for t in items if t.tag == n}))})"
                     for n in names)
    return attrs, text


def _tags(data: ReportData) -> str:
    if data.options.db is None:
        return ('<p class="note">No annotation database for this data root: tag failures with '
                "<code>python -m workbench.annotate</code> (<code>auto --results DIR</code> tags "
                "every error from its conditions) or on the review page (<code>python -m "
                "workbench.review --report DIR</code>); they are grouped here.</p>")
    table = data.tag_table
    split = table.split
    rows = "".join(
        f'<tr><td class="l">{filter_link(tag, _tag_attr(tag), "1", "tag " + tag)}</td>'
        f"<td>{events}</td><td>{human}</td><td>{auto}</td><td>{both}</td></tr>"
        for tag, (events, human, auto, both) in table.rows.items())
    return (f"<p>{split['events']} error events: {split['human']} tagged by a reviewer, "
            f"{split['auto_only']} only automatically, {split['untagged']} untagged "
            f"(database <code>{e(data.options.db)}</code>).</p>"
            f'<table><tr><th class="l">tag</th><th>events</th><th>human</th><th>auto</th>'
            f"<th>both</th></tr>{rows}</table>")


def _errors(data: ReportData) -> str:
    table = data.errors
    bins = table.conditions.bins()
    labels = {c.name: c.labels for c in CONDITIONS}
    r = table.records
    boxes = data.listed_boxes
    rows = []
    numbers = data.listed_rows
    for i in range(len(table)):
        n = int(numbers[i])
        kind, code = str(r.kind[i]), str(table.error[i])
        frame = int(r.frame[i])
        attrs = " ".join(f'data-bin-{c.name}="{e(labels[c.name][bins[c.name][i]])}"'
                         for c in CONDITIONS)
        tag_attrs, tag_text = _row_tags(data, str(table.event_id[i]))
        # The short line shows; the whole explanation opens under it.
        explanation = (f"<details><summary>{e(table.line[i])}</summary>{e(table.text[i])}"
                       f"</details>" if table.text[i] else "")
        rows.append(
            f'<tr class="err" id="row-{n}" data-event-id="{e(table.event_id[i])}" '
            f'data-seq="{e(r.sequence[i])}" data-frame="{int(r.frame[i])}" '
            f'data-kind="{e(kind)}" data-error="{e(code)}" data-cause="{e(table.cause[i])}" '
            f'data-blame="{e(table.blame[i])}" {attrs}{tag_attrs}>'
            f"<td>{n}</td><td class=l>{e(table.event_id[i])}</td>"
            f"<td class=l>{event_viewer_link(table, i, boxes, f'frame {frame}')}</td>"
            f'<td class="l code-{code}">{e(code)}</td><td class=l>{e(table.cause[i])}</td>'
            f"<td class=l>{explanation}</td>"
            f"<td class=l>{e(_conditions_text(data, i))}</td><td class=l>{e(table.blame[i])}"
            f"</td><td>{margin_text(table.margin[i])}</td><td class=l>{e(tag_text)}</td></tr>")
    listed = (f"{len(table)} error events, one per row of <a href=\"errors.csv\">errors.csv</a>"
              if not data.errors_capped else
              f"{data.error_counts.rows} error events in <a href=\"errors.csv\">errors.csv</a>; "
              f"listed here: {len(table)}, the first {listing.LISTED_PER_CODE} of each error "
              f"kind in the file's order (the counts above are of every event)")
    return (f"<p>{listed} (row number = CSV data row; error: the devkit's kind, FN split into "
            f"MISS, DROP and FN; cause and explanation: workbench/analysis/explain.py).</p>"
            f'<div id="filter-banner"><span></span><a class=filter id="filter-clear">show all'
            f"</a></div><table><tr><th>row</th><th class=l>event id</th><th class=l>viewer</th>"
            f"<th class=l>error</th>"
            f"<th class=l>cause</th><th class=l>explanation</th><th class=l>conditions</th>"
            f"<th class=l>blame</th><th>margin</th><th class=l>tags</th></tr>"
            f"{''.join(rows)}</table>")


def render_page(data: ReportData, figures: dict[str, str], gallery: list[GalleryItem]) -> str:
    """The whole of index.html."""
    row_of_event = {str(eid): int(n) for eid, n in zip(data.errors.event_id, data.listed_rows,
                                                       strict=True)}
    parts = [("summary", "Summary", _summary(data)),
                ("clear", "CLEAR MOT", _clear_table(data)),
                ("hota", "HOTA", _hota_tables(data, figures)),
                ("matching", "Matching errors by affinity", sections.matching(data)),
                ("histograms", "Error histograms by condition",
                 sections.histograms(data, figures)),
                ("blame", "Error blame", sections.blame(data, figures)),
                ("tags", "Failures by tag", _tags(data)),
                ("margins", "Decision margins", sections.decisions(data, figures)),
                ("gallery", "Failure gallery", _gallery(data, gallery, row_of_event))]
    if data.comparison is not None:
        parts.append(("compare", "Comparison", _comparison(data, row_of_event)))
    parts.append(("errors", "Errors", _errors(data)))
    nav = "".join(f'<a href="#{sid}">{e(title)}</a>' for sid, title, _ in parts)
    body = "\n".join(f'<section id="{sid}"><h2>{e(title)}</h2>{content}</section>'
                     for sid, title, content in parts)
    o = data.options
    return (f'<!DOCTYPE html><html lang="en"><head><meta charset="utf-8"><title>Tracking '
            f"report: {e(', '.join(o.seqs))}</title><style>{_STYLE}{colour_css()}</style></head>"
            f"<body>"
            f"<header><h1>Tracking error report</h1><div>{e(o.cls)} &middot; sequences "
            f"<code>{e(', '.join(o.seqs))}</code> &middot; {e(o.mode.upper())}</div></header>"
            f"<nav>{nav}</nav><main>{body}</main><script>{SCRIPT}</script></body></html>\n")
