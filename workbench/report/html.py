"""Small HTML pieces of the report's page: escaping, number cells, the error-table filter links.

A filter link (:func:`filter_link`) names up to two data attributes and their values; the
page's script shows the error-table rows (``tr.err``) that carry all of them and hides the rest
(it never removes or re-creates rows).
"""

from __future__ import annotations

import html
import math

import numpy as np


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
})();
"""
