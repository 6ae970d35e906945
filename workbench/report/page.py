"""index.html: one self-contained page (inline CSS and script, local PNGs, no network).

The data attributes every error element carries are the contract with the review page
(:mod:`workbench.report`'s docstring). Text goes through :func:`html.escape`.
"""

from __future__ import annotations

import html
import math
import re
import shlex

import numpy as np

from workbench.analysis.blame import FAILURE_MODES, ORACLE_RUNS, PART_NAMES
from workbench.analysis.events import ERROR_KINDS, describe_event
from workbench.analysis.histograms import CONDITIONS
from workbench.analysis.margins import DECISION_LIMIT
from workbench.report.build import ReportData, blame_counts
from workbench.report.gallery import GROUPS, GalleryItem, group_of

CLEAR_COLUMNS = (("MOTA", "mota", "pct"), ("MOTP", "motp", "pct"), ("MODA", "moda", "pct"),
                 ("Prec", "precision", "pct"), ("Rec", "recall", "pct"), ("TP", "tp", "int"),
                 ("FP", "fp", "int"), ("FN", "fn", "int"), ("IDS", "ids", "int"),
                 ("FRAG", "frag", "int"), ("MT", "n_mt", "int"), ("PT", "n_pt", "int"),
                 ("ML", "n_ml", "int"))
HOTA_COLUMNS = ("hota", "deta", "assa", "loca", "detre", "detpr", "assre", "asspr", "owta")
HOTA_NAMES = {"hota": "HOTA", "deta": "DetA", "assa": "AssA", "loca": "LocA", "detre": "DetRe",
              "detpr": "DetPr", "assre": "AssRe", "asspr": "AssPr", "owta": "OWTA"}
TOP_DECISIONS = 25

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
.kind-FP{color:#d62728}.kind-FN{color:#1f77b4}.kind-IDS{color:#9467bd}.kind-FRAG{color:#ff7f0e}
"""

# Filters the error table by data attributes; only standard DOM calls, no network.
_SCRIPT = """
(function(){
  var banner=document.getElementById('filter-banner');
  var rows=Array.prototype.slice.call(document.querySelectorAll('tr.err'));
  function show(attr,value,label){
    var n=0;
    rows.forEach(function(r){var ok=attr===null||r.getAttribute(attr)===value;
      r.style.display=ok?'':'none';if(ok){n++;}});
    if(attr===null){banner.style.display='none';return;}
    banner.style.display='block';
    banner.firstChild.textContent='showing '+n+' error rows with '+label+' ';
  }
  document.querySelectorAll('a.filter').forEach(function(a){
    a.addEventListener('click',function(){
      show(a.getAttribute('data-attr'),a.getAttribute('data-value'),a.getAttribute('data-label'));
      document.getElementById('errors').scrollIntoView();
    });
  });
  var clear=document.getElementById('filter-clear');
  if(clear){clear.addEventListener('click',function(){show(null);});}
})();
"""


def _e(text) -> str:
    return html.escape(str(text), quote=True)


def _cell(value, fmt: str) -> str:
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return "n/a"
    return f"{100 * value:.2f}" if fmt == "pct" else f"{value:g}" if fmt == "num" else str(value)


def _filter_link(text, attr: str, value: str, label: str) -> str:
    return (f'<a class="filter" data-attr="{_e(attr)}" data-value="{_e(value)}" '
            f'data-label="{_e(label)}">{_e(text)}</a>')


def _event_link(event_id: str, text: str | None = None) -> str:
    """A link that shows the event's row of the error table."""
    return _filter_link(text if text is not None else event_id, "data-event-id", event_id,
                        event_id)


def _margin(value: float) -> str:
    if np.isnan(value):
        return "n/a"
    return "&gt;bound" if np.isinf(value) else f"{value:.3f}"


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
    lines = [f"<p>{len(o.seqs)} sequence(s) of <code>{_e(o.root)}</code>, class {_e(o.cls)}, "
             f"CLEAR MOT and errors in <b>{_e(o.mode.upper())}</b>"
             + (f" (IoU &ge; {data.config.threshold:g})" if data.config else "")
             + (f", saved results <code>{_e(o.results)}</code>" if o.results else
                ", tracked here with the model's settings") + ".</p>"]
    if t is not None:
        h2 = data.hota.get("2d")
        h3 = data.hota.get("3d")
        lines.append(f"<p><b>MOTA {_cell(t.mota, 'pct')} %</b>, MOTP {_cell(t.motp, 'pct')} %, "
                     f"FP {t.fp}, FN {t.fn}, IDS {t.ids}, FRAG {t.frag}"
                     + (f"; HOTA 2D {_cell(h2.total.hota, 'pct')} %" if h2 else "")
                     + (f", HOTA 3D {_cell(h3.total.hota, 'pct')} %" if h3 else "") + ".</p>")
    else:
        lines.append('<p class="note">No labels of the class: no metrics, no errors.</p>')
    missing = sorted({k for a in data.analyses for k, v in a.run.sequence.sensors.items()
                      if not v})
    if missing:
        lines.append(f'<p class="note">Missing in the data: {_e(", ".join(missing))} (no '
                     f'image crops or lighting without images: BEV sketches instead).</p>')
    return "\n".join(lines)


def _clear_table(data: ReportData) -> str:
    head = "".join(f"<th>{name}{' %' if fmt == 'pct' else ''}</th>"
                   for name, _, fmt in CLEAR_COLUMNS)
    rows = []
    items = list(data.per_sequence.items())
    if data.total is not None:
        items.append(("TOTAL", data.total))
    for name, m in items:
        cells = "".join(f"<td>{_cell(getattr(m, f), fmt)}</td>" for _, f, fmt in CLEAR_COLUMNS)
        rows.append(f'<tr{" class=total" if name == "TOTAL" else ""}><td class="l">{_e(name)}'
                    f"</td>{cells}</tr>")
    return (f'<table><tr><th class="l">sequence</th>{head}</tr>{"".join(rows)}</table>'
            '<p class="note">Devkit semantics (shared/notes/kitti-eval.md); MT/PT/ML are '
            "trajectory counts; totals are sums of counts, not averages.</p>")


def _hota_tables(data: ReportData, figures: dict[str, str]) -> str:
    if not data.hota:
        return '<p class="note">No HOTA without labels.</p>'
    out = []
    head = "".join(f"<th>{HOTA_NAMES[c]} %</th>" for c in HOTA_COLUMNS)
    for mode, h in data.hota.items():
        rows = []
        for name, m in [*h.per_sequence.items(), ("TOTAL", h.total)]:
            d = m.as_dict()
            cells = "".join(f"<td>{_cell(d[c], 'pct')}</td>" for c in HOTA_COLUMNS)
            rows.append(f'<tr{" class=total" if name == "TOTAL" else ""}><td class="l">'
                        f"{_e(name)}</td>{cells}</tr>")
        img = figures.get(f"hota_{mode}")
        out.append(f"<h3>HOTA in {mode.upper()} ({'image-box IoU' if mode == '2d' else '3D IoU'}"
                   f")</h3><div class=grid><table><tr><th class=l>sequence</th>{head}</tr>"
                   f"{''.join(rows)}</table>"
                   + (f'<img src="{_e(img)}" alt="HOTA {mode} against alpha">' if img else "")
                   + "</div>")
    out.append('<p class="note">HOTA, DetA, AssA, LocA: means over alpha = 0.05 ... 0.95 '
               "(tracker/metrics/hota.py); the GT and results scored are those the devkit's "
               "rules do not ignore.</p>")
    return "\n".join(out)


def _matching_section() -> str:
    return ('<p class="note">tracker.evaluate_matching exists: run <code>python -m '
            "tracker.evaluate_matching</code> for its table (not yet embedded here).</p>")


def _histograms(data: ReportData, figures: dict[str, str]) -> str:
    out = ['<p class="note">Bars: share of the detections per bin; line: link error rate '
           "(wrongly decided candidate links, log scale); lower panel: errors per bin. Every "
           "count links to its rows of the error table (and errors.csv, column bin_&lt;"
           "condition&gt;).</p><div class=grid>"]
    for h in data.histograms:
        c = h.condition
        rows = []
        for b, label in enumerate(c.labels):
            rate = h.link_error_rate[b]
            cells = [f'<td class="l">{_e(label)}</td><td>{h.detections[b]}</td>',
                     f"<td>{'n/a' if np.isnan(rate) else f'{100 * rate:.2f}'}</td>"]
            for kind in ERROR_KINDS:
                n = int(h.errors[kind][b])
                cells.append("<td>" + (_filter_link(n, f"data-bin-{c.name}", label,
                                                    f"{c.label} = {label}") if n else "0")
                             + "</td>")
            rows.append(f"<tr>{''.join(cells)}</tr>")
        kinds = "".join(f"<th>{k}</th>" for k in ERROR_KINDS)
        img = figures.get(f"hist_{c.name}")
        out.append(f'<div class="hist" id="hist-{c.name}"><h3>{_e(c.label)}</h3>'
                   + (f'<img src="{_e(img)}" alt="{_e(c.label)} histogram">' if img else "")
                   + f'<table><tr><th class="l">bin</th><th>detections</th>'
                   f"<th>link err %</th>{kinds}</tr>{''.join(rows)}</table></div>")
    out.append("</div>")
    return "\n".join(out)


def _blame(data: ReportData, figures: dict[str, str]) -> str:
    if not data.has_blame:
        reason = ("saved results have no window records to re-solve" if data.options.results
                  else "blame was not computed (--no-blame)" if not data.options.blame
                  else "no labels")
        return f'<p class="note">No blame: {_e(reason)}.</p>'
    counts = blame_counts(data.errors)
    kinds = "".join(f"<th>{k}</th>" for k in ERROR_KINDS)
    rows = []
    for mode in FAILURE_MODES:
        if mode not in counts:
            continue
        cells = "".join("<td>" + (_filter_link(n, "data-blame-kind", f"{mode}|{k}",
                                               f"blame {mode}, {k}") if n else "0") + "</td>"
                        for k, n in counts[mode].items())
        total = sum(counts[mode].values())
        rows.append(f'<tr><td class="l">{_filter_link(mode, "data-blame", mode, "blame " + mode)}'
                    f"</td>{cells}<td>{total}</td></tr>")
    # By condition: failure mode x gallery group.
    groups = group_of(data.errors)
    group_head = "".join(f"<th>{g}</th>" for g in GROUPS)
    group_rows = []
    for mode in FAILURE_MODES:
        if mode not in counts:
            continue
        cells = "".join(f"<td>{int(((data.errors.blame == mode) & (groups == g)).sum())}</td>"
                        for g in GROUPS)
        group_rows.append(f'<tr><td class="l">{_e(mode)}</td>{cells}</tr>')
    def parts(name: str) -> str:
        if name not in ORACLE_RUNS:
            return "the run itself"
        return ", ".join(PART_NAMES[p] for p in ORACLE_RUNS[name])

    runs = "".join(f'<tr><td class="l">{_e(name)}</td><td class="l">{_e(parts(name))}</td>'
                   f"<td>{_cell(v, 'pct')}</td></tr>" for name, v in data.oracle_mota.items())
    check = ("the re-solve with the model's own costs reproduces the run's tracks"
             if data.baseline_reproduced else
             "WARNING: the re-solve with the model's own costs did not reproduce the run")
    imgs = "".join(f'<img src="{_e(figures[k])}" alt="{k}">' for k in ("blame", "oracles")
                   if k in figures)
    return (f'<div class=grid><table><tr><th class="l">failure mode</th>{kinds}<th>all</th></tr>'
            f"{''.join(rows)}</table><table><tr><th class=l>failure mode</th>{group_head}</tr>"
            f"{''.join(group_rows)}</table>"
            f'<table><tr><th class="l">oracle run</th><th class="l">ground truth for</th>'
            f"<th>MOTA %</th></tr>{runs}</table></div><div class=grid>{imgs}</div>"
            f'<p class="note">Each window re-solved with ground-truth costs for one part at a '
            f"time (workbench/analysis/blame.py); an error is blamed on the part whose oracle "
            f"removes it; oracle MOTA is an upper bound for improving that part alone; "
            f"{_e(check)}.</p>")


def _decisions(data: ReportData, figures: dict[str, str], row_of_event: dict[str, int]) -> str:
    if not data.decisions:
        return '<p class="note">No decision margins (no window records).</p>'
    e = data.errors
    order = np.argsort(np.where(np.isnan(e.margin), np.inf, e.margin), kind="stable")
    order = [i for i in order if np.isfinite(e.margin[i])][:TOP_DECISIONS]
    err_rows = "".join(
        f'<tr class="decision" data-event-id="{_e(e.event_id[i])}" '
        f'data-seq="{_e(e.records.sequence[i])}" data-frame="{int(e.records.frame[i])}">'
        f'<td class="l">{_event_link(str(e.event_id[i]))}</td>'
        f"<td class=l>{_e(e.decision[i])}</td><td>{_margin(e.margin[i])}</td>"
        f"<td>{_margin(abs(e.reduced_cost[i]))}</td><td class=l>{_e(e.blame[i])}</td></tr>"
        for i in order)
    fragile = []
    for d in data.decisions:
        ok = d.correct & np.isfinite(d.margin)
        for j in np.flatnonzero(ok):
            fragile.append((float(d.margin[j]), d, int(j)))
    fragile.sort(key=lambda x: x[0])
    gt_of = {a.run.sequence.name: a.run.detection_gt_id for a in data.analyses}

    def ends(d, j: int) -> str:
        gt = gt_of[d.sequence]
        text = f"det {int(d.src[j])} (gt {int(gt[d.src[j]])})"
        if d.kind[j] == "link":
            text += f" &rarr; det {int(d.dst[j])} (gt {int(gt[d.dst[j]])})"
        return text

    frag_rows = "".join(
        f'<tr><td class="l">{_e(d.sequence)}</td><td>{int(d.frame[j])}</td>'
        f'<td class="l">{_e(d.kind[j])} {"chosen" if d.chosen[j] else "rejected"}</td>'
        f"<td class=l>{ends(d, j)}</td><td>{m:.3f}</td>"
        f"<td>{abs(float(d.reduced_cost[j])):.3f}</td></tr>"
        for m, d, j in fragile[:TOP_DECISIONS])
    n_total = sum(len(d) for d in data.decisions)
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
            + (f'<img src="{_e(img)}" alt="margin distribution">' if img else "") + "</div>")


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
    frames = {a.run.sequence.name: a.run.sequence.num_frames for a in data.analyses}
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
            kind = str(r.kind[i])
            blame = data.errors.blame[i] or "n/a"
            figs.append(
                f'<figure class="item" data-event-id="{_e(eid)}" data-seq="{_e(seq)}" '
                f'data-frame="{frame}" data-kind="{_e(kind)}"><img src="{_e(it.image)}" '
                f'alt="{_e(eid)} ({it.kind_of_picture})"><figcaption><b class="kind-{kind}">'
                f"{_e(_describe(data, i))}</b> &middot; seq {_e(seq)} frame {frame}<br>"
                f"{_e(_conditions_text(data, i))}<br>blame <b>{_e(blame)}</b>, margin "
                f"{_margin(data.errors.margin[i])} ({_e(_decision_text(data, i))}) &middot; "
                f"{_event_link(eid, f'errors.csv row {row_of_event[eid]}')}"
                f'<code class="cmd">{_e(replay_commands(data, seq, frame, frames[seq]))}</code>'
                f"</figcaption></figure>")
        out.append(f"<h3>{_e(group)} ({len(chosen)})</h3><div class=grid>{''.join(figs)}</div>")
    kinds = {it.kind_of_picture for it in items}
    note = ("image crops: GT white, tracks coloured by id, the error thick" if "crop" in kinds
            else "") + ("; " if len(kinds) == 2 else "") + \
        ("bird's-eye sketches (no images): GT white outlines, detections grey, tracks filled "
         "with their last 10 frames as trails, the error thick" if "bev" in kinds else "")
    return f'<p class="note">{_e(note)}.</p>' + "\n".join(out)


def _comparison(data: ReportData, row_of_event: dict[str, int]) -> str:
    c = data.comparison
    if c is None:
        return ""
    rows = "".join(f'<tr><td class="l">{_e(k)}</td><td>{a:.4g}</td><td>{b:.4g}</td>'
                   f"<td>{a - b:+.4g}</td></tr>" for k, (a, b) in c.deltas.items())
    intro = "".join(f"<li>{_event_link(str(data.errors.event_id[i]))}</li>"
                    for i in c.introduced[:50])
    fixed = "".join(f"<li>{_e(r['event_id'])}</li>" for r in c.fixed[:50])
    verdict = "no change" if not c.changed else \
        f"{len(c.fixed)} error(s) fixed, {len(c.introduced)} introduced"
    return (f"<p>This run against <code>{_e(c.other)}</code>: <b>{_e(verdict)}</b> (events "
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
    from workbench.annotate.summary import group_by_tag, source_split

    split = source_split(data.tags)
    rows = "".join(
        f'<tr><td class="l">{_filter_link(g.tag, _tag_attr(g.tag), "1", "tag " + g.tag)}</td>'
        f"<td>{len(g.event_ids)}</td><td>{g.human}</td><td>{g.auto}</td><td>{g.both}</td></tr>"
        for g in group_by_tag(data.tags))
    return (f"<p>{split['events']} error events: {split['human']} tagged by a reviewer, "
            f"{split['auto_only']} only automatically, {split['untagged']} untagged "
            f"(database <code>{_e(data.options.db)}</code>).</p>"
            f'<table><tr><th class="l">tag</th><th>events</th><th>human</th><th>auto</th>'
            f"<th>both</th></tr>{rows}</table>")


def _errors(data: ReportData) -> str:
    e = data.errors
    bins = e.conditions.bins()
    labels = {c.name: c.labels for c in CONDITIONS}
    rows = []
    for i in range(len(e)):
        r = e.records
        kind = str(r.kind[i])
        attrs = " ".join(f'data-bin-{c.name}="{_e(labels[c.name][bins[c.name][i]])}"'
                         for c in CONDITIONS)
        tag_attrs, tag_text = _row_tags(data, str(e.event_id[i]))
        rows.append(
            f'<tr class="err" id="row-{i + 1}" data-event-id="{_e(e.event_id[i])}" '
            f'data-seq="{_e(r.sequence[i])}" data-frame="{int(r.frame[i])}" '
            f'data-kind="{_e(kind)}" data-blame="{_e(e.blame[i])}" '
            f'data-blame-kind="{_e(e.blame[i])}|{_e(kind)}" {attrs}{tag_attrs}>'
            f"<td>{i + 1}</td><td class=l>{_e(e.event_id[i])}</td>"
            f'<td class="l kind-{kind}">{_e(_describe(data, i))}</td>'
            f"<td class=l>{_e(_conditions_text(data, i))}</td><td class=l>{_e(e.blame[i])}</td>"
            f"<td>{_margin(e.margin[i])}</td><td class=l>{_e(tag_text)}</td></tr>")
    return (f'<p>{len(e)} error events, one per row of <a href="errors.csv">errors.csv</a> '
            f"(row number = CSV data row).</p>"
            f'<div id="filter-banner"><span></span><a class=filter id="filter-clear">show all'
            f"</a></div><table><tr><th>row</th><th class=l>event id</th><th class=l>event</th>"
            f"<th class=l>conditions</th><th class=l>blame</th><th>margin</th>"
            f"<th class=l>tags</th></tr>"
            f"{''.join(rows)}</table>")


def render_page(data: ReportData, figures: dict[str, str], gallery: list[GalleryItem]) -> str:
    """The whole of index.html."""
    row_of_event = {str(eid): i + 1 for i, eid in enumerate(data.errors.event_id)}
    sections = [("summary", "Summary", _summary(data)),
                ("clear", "CLEAR MOT", _clear_table(data)),
                ("hota", "HOTA", _hota_tables(data, figures)),
                ("matching", "Matching errors by affinity", _matching_section()),
                ("histograms", "Error histograms by condition", _histograms(data, figures)),
                ("blame", "Error blame", _blame(data, figures)),
                ("tags", "Failures by tag", _tags(data)),
                ("margins", "Decision margins", _decisions(data, figures, row_of_event)),
                ("gallery", "Failure gallery", _gallery(data, gallery, row_of_event))]
    if data.comparison is not None:
        sections.append(("compare", "Comparison", _comparison(data, row_of_event)))
    sections.append(("errors", "Errors", _errors(data)))
    nav = "".join(f'<a href="#{sid}">{_e(title)}</a>' for sid, title, _ in sections)
    body = "\n".join(f'<section id="{sid}"><h2>{_e(title)}</h2>{content}</section>'
                     for sid, title, content in sections)
    o = data.options
    return (f'<!DOCTYPE html><html lang="en"><head><meta charset="utf-8"><title>Tracking '
            f"report: {_e(', '.join(o.seqs))}</title><style>{_STYLE}</style></head><body>"
            f"<header><h1>Tracking error report</h1><div>{_e(o.cls)} &middot; sequences "
            f"<code>{_e(', '.join(o.seqs))}</code> &middot; {_e(o.mode.upper())}</div></header>"
            f"<nav>{nav}</nav><main>{body}</main><script>{_SCRIPT}</script></body></html>\n")
