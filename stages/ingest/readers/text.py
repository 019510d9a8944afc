"""Line-accurate parsing of delimited text pose logs (CSV, Unity logs, TUM).

The parser keeps the 1-based source line of every row so that every error names it. Rows are
split and converted with pandas' C parser (fast), and only on failure does the code look at
the offending line again to say what is wrong with it.
"""

from __future__ import annotations

import io
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from pipeline.errors import InputError

Array = NDArray[np.float64]


@dataclass(frozen=True, eq=False)
class Table:
    """Rows of a text table with their source lines.

    Attributes:
        header: column names (empty when the file has no header).
        lines: every line of the file (without line breaks).
        kept: (N,) 0-based indices into ``lines`` of the data rows.
        warnings: notes for the report (e.g. the dropped truncated last line).
        dropped_lines: lines read but discarded (the truncated last line).
    """

    header: tuple[str, ...]
    lines: list[str]
    kept: NDArray[np.int64]
    warnings: tuple[str, ...]
    dropped_lines: tuple[int, ...]

    @property
    def line(self) -> NDArray[np.int64]:
        """(N,) 1-based source line of each data row."""
        return self.kept + 1

    @property
    def rows(self) -> list[str]:
        """The data rows' text."""
        return [self.lines[i] for i in self.kept]

    def data_text(self) -> str:
        """The data rows joined by line breaks (pandas' input)."""
        k = self.kept
        if len(k) and k[-1] - k[0] == len(k) - 1:          # contiguous: one slice
            return "\n".join(self.lines[int(k[0]):int(k[-1]) + 1])
        return "\n".join(self.rows)


def _field_counts(raw: bytes, n_lines: int, delimiter: str | None) -> NDArray[np.int64]:
    """Fields per line, vectorised over the bytes (UTF-8 keeps ``\\n`` a single byte)."""
    b = np.frombuffer(raw, dtype=np.uint8)
    nl = np.flatnonzero(b == 10)
    ends = np.append(nl, len(b))[:n_lines]                  # exclusive end of each line
    starts = np.concatenate([[0], nl + 1])[:n_lines]
    if delimiter is None:
        sep = (b == 32) | (b == 9) | (b == 13) | (b == 10)
        marks = np.flatnonzero(~sep & np.concatenate([[True], sep[:-1]]))  # token starts
        extra = 0
    else:
        d = np.frombuffer(delimiter.encode(), dtype=np.uint8)
        if len(d) != 1:
            raise ValueError(f"delimiter must be one character, got {delimiter!r}")
        marks = np.flatnonzero(b == d[0])
        extra = 1
    return (np.searchsorted(marks, ends) - np.searchsorted(marks, starts) + extra).astype(
        np.int64)


#: Metadata keywords of marker-only exports (Qualisys TSV 3D: marker positions, no orientation).
MARKER_ONLY_KEYWORDS = ("NO_OF_MARKERS", "MARKER_NAMES")


def refuse_marker_only(path: Path, lines: list[str], limit: int = 64) -> None:
    """Raise when the first lines show a marker-only export (positions, no orientation)."""
    for k, ln in enumerate(lines[:limit]):
        key = ln.split("\t")[0].split(",")[0].strip().strip('"')
        if key in MARKER_ONLY_KEYWORDS:
            raise InputError(path, f"line {k + 1}",
                             f"this file has no orientation: a marker export ({key}: marker "
                             "positions only); the pipeline needs the object's full pose, "
                             "export the rigid body (6DOF) instead")


def read_table(path: Path, *, delimiter: str | None, comment: str, header: bool,
               n_fields: int | None = None, drop_unterminated_last: bool = False,
               skip_lines: int = 0) -> Table:
    """Split a text pose log into header and data rows, checking the field count of each row.

    Args:
        path: the file.
        delimiter: field separator (one character); ``None`` = runs of whitespace (TUM).
        comment: lines starting with this (after spaces) are skipped; blank lines too.
        header: whether the first non-comment line names the columns.
        n_fields: expected fields per row (None: the header's count, else the first row's).
        drop_unterminated_last: drop a last line without a line break even when it has the
            right field count (loggers that always end rows with a newline: a missing one
            means the file was cut).
        skip_lines: lines at the start of the file to skip (metadata before the table).

    Raises:
        InputError: file missing, not UTF-8, empty (no data rows), or a row (other than a
            truncated last one) with the wrong number of fields.
    """
    if not path.is_file():
        raise InputError(path, None, "pose stream file not found")
    raw = path.read_bytes()
    if raw.startswith(b"\xef\xbb\xbf"):
        raw = raw[3:]
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise InputError(path, f"byte {exc.start}", "not UTF-8 text") from None
    terminated = text.endswith("\n")
    lines = text.split("\n")
    if terminated:
        lines.pop()
    if "\r" in text:
        lines = [ln.rstrip("\r") for ln in lines]
    skip_first = " \t" + (comment or "")
    skipped = {i for i, ln in enumerate(lines) if not ln or ln[0] in skip_first}
    skipped = {i for i in skipped if not lines[i].strip()
               or (comment and lines[i].strip().startswith(comment))}
    skipped |= set(range(min(skip_lines, len(lines))))
    refuse_marker_only(path, lines)
    kept = np.array([i for i in range(len(lines)) if i not in skipped], dtype=np.int64) \
        if skipped else np.arange(len(lines), dtype=np.int64)
    if not kept.size:
        raise InputError(path, None, "empty file (no data rows)")
    names: tuple[str, ...] = ()
    if header:
        names = tuple(_unquote(c) for c in _split(lines[int(kept[0])], delimiter))
        kept = kept[1:]
        if not kept.size:
            raise InputError(path, None, "empty file (a header but no data rows)")
    counts_all = _field_counts(raw, len(lines), delimiter)
    counts = counts_all[kept]
    if n_fields is None:
        n_fields = len(names) if names else int(counts[0])
    warnings: list[str] = []
    dropped: list[int] = []
    last_cut = not terminated and int(kept[-1]) == len(lines) - 1
    if last_cut and (counts[-1] != n_fields or drop_unterminated_last):
        warnings.append(f"line {int(kept[-1]) + 1}: truncated last line dropped "
                        f"({int(counts[-1])} of {n_fields} fields, no line break)")
        dropped.append(int(kept[-1]) + 1)
        kept, counts = kept[:-1], counts[:-1]
        if not kept.size:
            raise InputError(path, None, "empty file (only a truncated line)")
    bad = np.flatnonzero(counts != n_fields)
    if bad.size:
        k = int(bad[0])
        raise InputError(path, f"line {int(kept[k]) + 1}",
                         f"expected {n_fields} fields, got {int(counts[k])}")
    return Table(names, lines, kept, tuple(warnings), tuple(dropped))


def _unquote(name: str) -> str:
    """A header name without surrounding spaces and quotes (``"pos x"`` -> ``pos x``)."""
    name = name.strip()
    if len(name) >= 2 and name[0] == name[-1] and name[0] in "\"'":
        name = name[1:-1].strip()
    return name


def _split(row: str, delimiter: str | None) -> list[str]:
    return row.split() if delimiter is None else row.split(delimiter)


def count_fields(row: str, delimiter: str | None) -> int:
    """Number of fields of one row."""
    return len(row.split()) if delimiter is None else row.count(delimiter) + 1


def parse_columns(path: Path, table: Table, delimiter: str | None, wanted: dict[str, int],
                  int_roles: tuple[str, ...] = ()) -> dict[str, np.ndarray]:
    """Convert the wanted columns (role -> 0-based index) to float64 (int64 for ``int_roles``).

    Raises:
        InputError: a non-numeric or non-finite value, naming the line, column and text.
    """
    import pandas as pd

    sep = r"\s+" if delimiter is None else delimiter
    usecols = sorted(set(wanted.values()))
    df = pd.read_csv(io.StringIO(table.data_text()), sep=sep, header=None, usecols=usecols,
                     engine="c", keep_default_na=False,
                     na_filter=False, skip_blank_lines=False)
    out: dict[str, np.ndarray] = {}
    for role, idx in wanted.items():
        col = df[idx]
        name = table.header[idx] if table.header else f"{idx + 1}"
        label = f"column {name!r} ({role})" if table.header else f"column {name} ({role})"
        if role in int_roles:
            if col.dtype.kind not in "iu":
                _raise_bad(path, table, idx, delimiter, label, integer=True)
            out[role] = col.to_numpy(dtype=np.int64)
            continue
        if col.dtype.kind not in "fiu":
            _raise_bad(path, table, idx, delimiter, label, integer=False)
        vals = col.to_numpy(dtype=np.float64)
        bad = np.flatnonzero(~np.isfinite(vals))
        if bad.size:
            k = int(bad[0])
            text = _split(table.lines[int(table.kept[k])], delimiter)[idx].strip()
            raise InputError(path, f"line {table.line[k]}", f"non-finite value {text!r} in {label}")
        out[role] = vals
    return out


def _raise_bad(path: Path, table: Table, idx: int, delimiter: str | None, label: str,
               integer: bool) -> None:
    """Find the first bad value of a column that pandas could not convert, and raise."""
    for k, row in enumerate(table.rows):
        text = _split(row, delimiter)[idx].strip()
        if text == "":
            what = "missing value"
        else:
            try:
                v = float(text)
            except ValueError:
                what = f"non-numeric value {text!r}"
            else:
                if not np.isfinite(v):
                    what = f"non-finite value {text!r}"
                elif integer and not text.lstrip("+-").isdigit():
                    what = f"non-integer value {text!r}"
                else:
                    continue
        raise InputError(path, f"line {table.line[k]}", f"{what} in {label}")
    raise InputError(path, None, f"unreadable values in {label}")
