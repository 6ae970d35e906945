"""Small HTML pieces of the report's page: escaping, number cells, the error-table filter links,
the links into the viewer and the colours' CSS.

A filter link (:func:`filter_link`) names up to two data attributes and their values; the
page's script shows the error-table rows (``tr.err``) that carry all of them and hides the rest
(it never removes or re-creates rows).

A viewer link (:func:`viewer_link`) is ``_review/view?seq=SEQ&frame=N[&box=K]`` (relative,
class ``viewer``, ``data-seq``, ``data-frame``, ``data-box``): ``python -m workbench.review
--report DIR`` answers it with rerun's web viewer on that recording at that frame, paused, the
event's error box K selected (:func:`workbench.analysis.errors.box_instances`; rendering the
recording first when it is missing); a page opened from the file system has no server behind
it, and its script says so on a click instead of following a dead link.
"""

from __future__ import annotations

import html
import math
from urllib.parse import urlencode

import numpy as np

from workbench.analysis.errors import box_instances
from workbench.analysis.events import ERROR_CODES
from workbench.palette import ERROR_COLOURS, hex_colour, legend, track_colour

#: Where the review server answers a viewer link (:mod:`workbench.review`).
VIEWER_PATH = "_review/view"


def e(text) -> str:
    """``text`` escaped for HTML text and attribute values."""
    return html.escape(str(text), quote=True)


def cell(value, fmt: str) -> str:
    """A table value: ``pct`` (a fraction as a percentage), ``num``, or as it is; ``n/a`` for
    None and non-finite floats."""
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return "n/a"
    return f"{100 * value:.2f}" if fmt == "pct" else f"{value:g}" if fmt == "num" else str(value)


def filter_link(text, attr: str, value: str, label: str, attr2: str | None = None,
                value2: str | None = None) -> str:
    """A link that shows the error-table rows whose ``attr`` is ``value`` (and ``attr2`` is
    ``value2``, when given); ``label`` says what is shown."""
    second = (f' data-attr2="{e(attr2)}" data-value2="{e(value2)}"' if attr2 is not None
              else "")
    return (f'<a class="filter" data-attr="{e(attr)}" data-value="{e(value)}"{second} '
            f'data-label="{e(label)}">{e(text)}</a>')


def event_link(event_id: str, text: str | None = None) -> str:
    """A link that shows the event's row of the error table."""
    return filter_link(text if text is not None else event_id, "data-event-id", event_id,
                       event_id)


def viewer_href(sequence: str, frame: int, box: int | None = None) -> str:
    """The relative URL of a recording at a frame, error box ``box`` of that frame selected
    (None: nothing selected) (module docstring)."""
    query = {"seq": sequence, "frame": int(frame)}
    if box is not None:
        query["box"] = int(box)
    return f"{VIEWER_PATH}?{urlencode(query)}"


def viewer_link(sequence: str, frame: int, text: str | None = None,
                box: int | None = None) -> str:
    """A link that opens the recording of ``sequence`` at ``frame``, paused, with the error
    box ``box`` selected, in a new tab."""
    label = text if text is not None else f"\u25b6 viewer at frame {int(frame)}"
    selected = "" if box is None else f", its error box {int(box)} selected"
    return (f'<a class="viewer" href="{e(viewer_href(sequence, frame, box))}" target="_blank" '
            f'rel="noopener" data-seq="{e(sequence)}" data-frame="{int(frame)}"'
            + ("" if box is None else f' data-box="{int(box)}"') +
            f' title="sequence {e(sequence)} at frame {int(frame)}{selected}, paused, in '
            f'rerun\'s web viewer (served by python -m workbench.review --report DIR)">'
            f"{e(label)}</a>")


def error_boxes(errors) -> np.ndarray:
    """(K,) each event's error box among its frame's (the ``box`` of its viewer link) of an
    :class:`~workbench.analysis.errors.ErrorTable`."""
    r = errors.records
    return box_instances(r.sequence, r.frame, errors.error, r.gt_id)


def event_viewer_link(errors, i: int, boxes: np.ndarray, text: str | None = None) -> str:
    """The viewer link of event ``i`` of an error table: its sequence, frame and error box
    (``boxes``: :func:`error_boxes` of the table)."""
    r = errors.records
    return viewer_link(str(r.sequence[i]), int(r.frame[i]), text, int(boxes[i]))


def colour_css() -> str:
    """CSS classes ``code-<ERROR_CODE>`` (text in the error's colour) and ``chip`` (a colour
    swatch): the palette the replay uses (:mod:`workbench.palette`)."""
    codes = "".join(f".code-{c}{{color:{hex_colour(ERROR_COLOURS[c])}}}" for c in ERROR_CODES)
    return (codes + ".chip{display:inline-block;width:1.6em;height:0.9em;margin-right:4px;"
            "vertical-align:middle;border:1px solid #0003}.legend span.entry{margin-right:14px;"
            "white-space:nowrap}")


def legend_html() -> str:
    """The colours of the page and the recording, each as a chip with its name and hex code."""
    entries = [f'<span class="entry"><span class="chip" style="background:{hex_colour(rgb)}">'
               f"</span>{e(name)} <code>{hex_colour(rgb)}</code></span>"
               for name, rgb in legend().items()]
    tracks = "".join(f'<span class="chip" style="background:{hex_colour(rgb)};width:0.6em">'
                     f"</span>" for rgb in track_colour(range(14)))
    entries.append(f'<span class="entry">{tracks} tracks: one colour per id, never an '
                   f"error's hue</span>")
    return f'<p class="legend">{"".join(entries)}</p>'


def margin_text(value: float) -> str:
    if np.isnan(value):
        return "n/a"
    return "&gt;bound" if np.isinf(value) else f"{value:.3f}"


#: Filters the error table by the links' data attributes; only standard DOM calls, no network.
SCRIPT = """
(function(){
  var banner=document.getElementById('filter-banner');
  var rows=Array.prototype.slice.call(document.querySelectorAll('tr.err'));
  function show(a,label){
    var n=0;
    rows.forEach(function(r){
      var ok=a===null||(r.getAttribute(a.getAttribute('data-attr'))===a.getAttribute('data-value')
        &&(!a.hasAttribute('data-attr2')||
           r.getAttribute(a.getAttribute('data-attr2'))===a.getAttribute('data-value2')));
      r.style.display=ok?'':'none';if(ok){n++;}});
    if(a===null){banner.style.display='none';return;}
    banner.style.display='block';
    banner.firstChild.textContent='showing '+n+' error rows with '+label+' ';
  }
  document.querySelectorAll('a.filter').forEach(function(a){
    if(a.id==='filter-clear'){return;}
    a.addEventListener('click',function(){
      show(a,a.getAttribute('data-label'));
      document.getElementById('errors').scrollIntoView();
    });
  });
  var clear=document.getElementById('filter-clear');
  if(clear){clear.addEventListener('click',function(){show(null);});}
  if(location.protocol==='file:'){
    document.querySelectorAll('a.viewer').forEach(function(a){
      a.addEventListener('click',function(ev){
        ev.preventDefault();
        alert('The viewer links need the review server: python -m workbench.review '+
              '--report DIR, then open this page at the address it prints.');
      });
    });
  }
})();
"""
