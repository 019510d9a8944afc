"""One self-contained HTML page with the whole report (figures embedded as data URIs)."""

from __future__ import annotations

import base64
import html
import re
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import pandas as pd

_CSS = """
body{font-family:system-ui,sans-serif;margin:2em auto;max-width:1200px;color:#222}
table{border-collapse:collapse;font-size:12px;margin:1em 0;max-width:100%}
td,th{border:1px solid #ccc;padding:2px 6px;text-align:right;overflow-wrap:anywhere}
th{white-space:normal}
.wide{overflow-x:auto;max-width:100%}
figure{margin:1em 0} figcaption{font-size:13px;color:#444;max-width:60em}
th{background:#f3f3f3} td:first-child,th:first-child{text-align:left}
.note{background:#fff8e0;border-left:4px solid #e0b000;padding:0.5em 1em}
code{background:#f3f3f3;padding:0 3px}
img{max-width:100%;border:1px solid #eee}
"""


def _inline(text: str) -> str:
    """Escape ``text`` and render Markdown's inline ```code``` and ``*emphasis*``."""
    out = []
    for k, part in enumerate(re.split(r"`([^`]*)`", text)):
        if k % 2:
            out.append(f"<code>{html.escape(part)}</code>")
        else:
            out.append(re.sub(r"(?<![\w*])\*([^*\s][^*]*?)\*(?![\w*])", r"<em>\1</em>",
                              html.escape(part)))
    return "".join(out)


def _md_table_to_html(md: str) -> str:
    """The Markdown the report writes (``#`` headings, pipe tables, paragraphs, inline code
    and emphasis) as HTML; a ``#`` heading is an ``h2`` like ``##`` (the page has its ``h1``)."""
    out = []
    in_table = False
    for ln in md.splitlines():
        if ln.startswith("|"):
            cells = [c.strip() for c in ln.strip().strip("|").split("|")]
            if all(set(c) <= set("-: ") and c for c in cells):
                continue
            tag = "th" if not in_table else "td"
            if not in_table:
                out.append("<table>")
                in_table = True
            out.append("<tr>" + "".join(f"<{tag}>{_inline(c)}</{tag}>" for c in cells)
                       + "</tr>")
            continue
        if in_table:
            out.append("</table>")
            in_table = False
        m = re.match(r"(#{1,6})\s+(.*)", ln)
        if m:
            level = max(2, len(m.group(1)))
            out.append(f"<h{level}>{_inline(m.group(2).strip())}</h{level}>")
        elif ln.strip():
            out.append(f"<p>{_inline(ln)}</p>")
    if in_table:
        out.append("</table>")
    return "\n".join(out)


def page(title: str, table1_md: str, differences: Sequence[str], figures: Mapping[str, Path],
         summary: pd.DataFrame, audit_rows: Sequence[Mapping[str, Any]],
         captions: Mapping[str, str] | None = None) -> str:
    """The HTML text (``captions``: figure name -> caption)."""
    parts = [f"<!doctype html><html><head><meta charset='utf-8'><title>{html.escape(title)}"
             f"</title><style>{_CSS}</style></head><body><h1>{html.escape(title)}</h1>"]
    parts.append("<h2>Table I: ours vs the paper</h2>")
    parts.append(_md_table_to_html(table1_md))
    parts.append("<div class='note'><b>What differs from the paper's setup</b><ul>"
                 + "".join(f"<li>{html.escape(d)}</li>" for d in differences) + "</ul></div>")
    parts.append("<h2>Activities</h2>")
    shown = summary.rename(columns=lambda c: str(c).replace("_", " "))
    parts.append("<div class='wide'>" + shown.to_html(
        index=False, na_rep="-", float_format=lambda v: f"{v:.4g}") + "</div>")
    parts.append("<h2>Figures</h2>")
    for k, (name, p) in enumerate(figures.items(), start=1):
        data = base64.b64encode(Path(p).read_bytes()).decode()
        cap = (captions or {}).get(name, "")
        parts.append(f"<figure><img alt='{html.escape(name)}' "
                     f"src='data:image/png;base64,{data}'><figcaption><b>Figure {k}</b> "
                     f"({html.escape(name)}). {html.escape(cap)}</figcaption></figure>")
    parts.append(f"<h2>Failure audit ({len(audit_rows)})</h2>")
    if audit_rows:
        parts.append("<div class='wide'><table><tr><th>activity</th><th>planner</th>"
                     "<th>instance</th><th>leg</th><th>cause</th><th>see it</th></tr>")
        for r in audit_rows:
            parts.append("<tr>" + "".join(
                f"<td>{html.escape(str(r.get(k) if r.get(k) is not None else '-'))}</td>"
                for k in ("activity", "planner", "instance", "leg", "cause"))
                + f"<td><code>{html.escape(str(r['view']))}</code></td></tr>")
        parts.append("</table></div>")
    else:
        parts.append("<p>No failed or skipped placements.</p>")
    parts.append("</body></html>")
    return "\n".join(parts)
