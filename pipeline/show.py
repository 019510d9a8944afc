"""``pipeline show``: a readable summary of any artifact the project writes (MCAP, Rerun file,
manifest / JSON, CSV / Parquet tables, the HTML report, Markdown, PNG figures)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from pipeline.errors import InputError


def describe(path: Path) -> dict[str, Any]:
    """A JSON-able description of an artifact; stage-specific records as a table."""
    if not path.exists():
        raise InputError(path, None, "file not found")
    if path.suffix == ".mcap":
        from pipeline.artifacts import McapReader

        r = McapReader(path)
        info: dict[str, Any] = {"kind": "mcap", **r.summary(), "metadata": r.metadata()}
        stage_name = info["metadata"].get("pipeline", {}).get("stage")
        if stage_name:
            from pipeline.registry import load_stages

            for st in load_stages():
                if st.name == stage_name:
                    table = st.summarize(path)
                    if table is not None:
                        info["table"] = table
        return info
    if path.suffix == ".rrd":
        from rerun.chunk import RrdReader

        try:
            chunks = list(RrdReader(str(path)).store().stream())
        except Exception as exc:  # noqa: BLE001
            raise InputError(path, None, f"unreadable Rerun file ({exc})") from None
        ents: dict[str, int] = {}
        for c in chunks:
            ents[str(c.entity_path)] = ents.get(str(c.entity_path), 0) + c.num_rows
        return {"kind": "rrd", "path": str(path), "chunks": len(chunks),
                "entities": dict(sorted(ents.items()))}
    if path.suffix == ".json":
        try:
            return {"kind": "json", "path": str(path), "content": json.loads(path.read_text())}
        except ValueError as exc:
            raise InputError(path, None, f"invalid JSON ({exc})") from None
    if path.suffix in (".csv", ".parquet"):
        return _describe_table(path)
    if path.suffix in (".html", ".htm"):
        return _describe_html(path)
    if path.suffix in (".md", ".txt", ".jsonl", ".toml"):
        text = path.read_text(errors="replace")
        return {"kind": "text", "path": str(path), "bytes": path.stat().st_size,
                "lines": text.count("\n"), "content": text[:4000]}
    if path.suffix == ".png":
        data = path.read_bytes()[:24]
        if data[:8] != b"\x89PNG\r\n\x1a\n":
            raise InputError(path, None, "not a PNG file")
        w, h = int.from_bytes(data[16:20], "big"), int.from_bytes(data[20:24], "big")
        return {"kind": "png", "path": str(path), "bytes": path.stat().st_size,
                "width_px": w, "height_px": h}
    raise InputError(path, None, f"unknown artifact type {path.suffix!r} (mcap, rrd, json, csv, "
                                 "parquet, html, md, txt, jsonl, toml or png)")


def _describe_table(path: Path, head: int = 20) -> dict[str, Any]:
    """Shape, columns and the first rows of a CSV or Parquet table."""
    import pandas as pd

    try:
        df = pd.read_csv(path) if path.suffix == ".csv" else pd.read_parquet(path)
    except Exception as exc:  # noqa: BLE001 - any parse error is the file's fault
        raise InputError(path, None, f"unreadable table ({str(exc).splitlines()[0]})") from None
    rows = json.loads(df.head(head).to_json(orient="records"))
    return {"kind": "table", "path": str(path), "rows": len(df), "columns":
            [{"name": str(c), "dtype": str(t)} for c, t in df.dtypes.items()], "head": rows}


def _describe_html(path: Path) -> dict[str, Any]:
    """Title, headings, tables and embedded images of an HTML page (the report's index)."""
    from html.parser import HTMLParser

    class _P(HTMLParser):
        def __init__(self) -> None:
            super().__init__()
            self.title, self.headings, self.tables, self.images = "", [], 0, 0
            self._in: str | None = None

        def handle_starttag(self, tag: str, attrs: list[tuple[str, str | None]]) -> None:
            if tag in ("title", "h1", "h2", "h3"):
                self._in = tag
                if tag != "title":
                    self.headings.append("")
            self.tables += tag == "table"
            self.images += tag == "img"

        def handle_endtag(self, tag: str) -> None:
            if tag == self._in:
                self._in = None

        def handle_data(self, data: str) -> None:
            if self._in == "title":
                self.title += data
            elif self._in:
                self.headings[-1] += data

    p = _P()
    p.feed(path.read_text(errors="replace"))
    return {"kind": "html", "path": str(path), "bytes": path.stat().st_size,
            "title": p.title.strip(), "headings": [h.strip() for h in p.headings],
            "tables": p.tables, "images": p.images}


def _table(rows: list[dict[str, Any]], max_rows: int = 60) -> str:
    if not rows:
        return "(no rows)"
    cols = list(rows[0])
    cells = [[_fmt(r.get(c)) for c in cols] for r in rows[:max_rows]]
    widths = [max(len(c), *(len(row[i]) for row in cells)) for i, c in enumerate(cols)]
    lines = ["  ".join(c.ljust(w) for c, w in zip(cols, widths, strict=True))]
    lines.append("  ".join("-" * w for w in widths))
    lines += ["  ".join(v.ljust(w) for v, w in zip(row, widths, strict=True)) for row in cells]
    if len(rows) > max_rows:
        lines.append(f"... {len(rows) - max_rows} more rows (use --json)")
    return "\n".join(lines)


def _fmt(v: Any) -> str:
    if isinstance(v, float):
        return f"{v:.4g}"
    return "" if v is None else str(v)


def render(info: dict[str, Any]) -> str:
    """Human-readable text for :func:`describe`'s result."""
    out = [f"{info['path']} ({info['kind']})"]
    if info["kind"] == "mcap":
        t0, t1 = info.get("start_time_ns"), info.get("end_time_ns")
        span = f"{(t1 - t0) / 1e9:.3f} s" if t0 is not None and t1 is not None else "-"
        out.append(f"profile {info['profile']}, library {info['library']}")
        out.append(f"{info['messages']} messages, time {t0} .. {t1} ns ({span})")
        out.append(_table([{"topic": c["topic"], "schema": c["schema"],
                            "encoding": c["encoding"], "messages": c["messages"]}
                           for c in info["channels"]]))
        for name, md in info["metadata"].items():
            out.append(f"metadata {name}:")
            out += [f"  {k} = {v if len(v) < 200 else v[:200] + '...'}" for k, v in md.items()]
        table = info.get("table")
        if table:
            for title, rows in table.items():
                out.append(f"\n{title}:")
                out.append(_table(rows))
    elif info["kind"] == "rrd":
        out.append(f"{info['chunks']} chunks")
        out.append(_table([{"entity": k, "rows": v} for k, v in info["entities"].items()]))
    elif info["kind"] == "table":
        out.append(f"{info['rows']} rows, {len(info['columns'])} columns")
        out.append(_table(info["columns"]))
        out.append("")
        out.append(_table(info["head"]))
    elif info["kind"] == "html":
        out.append(f"title {info['title']!r}, {info['bytes']} bytes, {info['tables']} tables, "
                   f"{info['images']} images")
        out += [f"  {h}" for h in info["headings"]]
    elif info["kind"] == "png":
        out.append(f"{info['width_px']} x {info['height_px']} px, {info['bytes']} bytes")
    elif info["kind"] == "text":
        out.append(f"{info['lines']} lines, {info['bytes']} bytes")
        out.append(info["content"])
    else:
        out.append(json.dumps(info["content"], indent=1)[:4000])
    return "\n".join(out)
