"""Line-accurate parsing of delimited text pose logs (CSV, Unity logs, TUM).

The parser keeps the 1-based source line of every row so that every error names it. Rows are
split and converted with pandas' C parser (fast), and only on failure does the code look at
the offending line again to say what is wrong with it.
"""

from __future__ import annotations

import io
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from pipeline.errors import InputError

Array = NDArray[np.float64]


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


#: Rows per pandas chunk (bounds the parser's temporary columns).
PARSE_CHUNK_ROWS = 200_000
#: Bytes per block when counting fields (bounds the temporary arrays).
BLOCK_BYTES = 1 << 23


@dataclass(frozen=True, eq=False)
class Table:
    """Rows of a text table with their source lines.

    The file's bytes are kept once; a line's text is decoded only when needed (the header,
    an error message), so memory stays near the file size.

    Attributes:
        header: column names (empty when the file has no header).
        raw: the file's bytes (without a UTF-8 byte-order mark).
        starts: (L,) byte offset of each line.
        ends: (L,) byte offset of each line's end (its line break, or the end of the file).
        kept: (N,) 0-based indices of the data rows among the lines.
        warnings: notes for the report (e.g. the dropped truncated last line).
        dropped_lines: lines read but discarded (the truncated last line).
    """

    header: tuple[str, ...]
    raw: bytes
    starts: NDArray[np.int64]
    ends: NDArray[np.int64]
    kept: NDArray[np.int64]
    warnings: tuple[str, ...]
    dropped_lines: tuple[int, ...]

    @property
    def line(self) -> NDArray[np.int64]:
        """(N,) 1-based source line of each data row."""
        return self.kept + 1

    def text(self, i: int) -> str:
        """The text of line ``i`` (0-based), without its line break."""
        return _decode(self.raw[int(self.starts[i]):int(self.ends[i])]).rstrip("\r")

    def row(self, k: int) -> str:
        """The text of data row ``k``."""
        return self.text(int(self.kept[k]))

    @property
    def rows(self) -> list[str]:
        """The data rows' text (decodes every row: for error paths only)."""
        return [self.row(k) for k in range(len(self.kept))]


def _decode(b: bytes) -> str:
    return b.decode("utf-8", errors="replace")


def _line_offsets(b: NDArray[np.uint8], terminated: bool) -> tuple[NDArray[np.int64],
                                                                 NDArray[np.int64]]:
    parts = [np.flatnonzero(b[a:a + BLOCK_BYTES] == 10) + a
             for a in range(0, len(b), BLOCK_BYTES)]
    nl = np.concatenate(parts).astype(np.int64) if parts else np.zeros(0, dtype=np.int64)
    starts = np.concatenate([[0], nl + 1]).astype(np.int64)
    ends = np.append(nl, len(b)).astype(np.int64)
    if terminated:
        starts, ends = starts[:-1], ends[:-1]
    return starts, ends


def _field_counts(b: NDArray[np.uint8], starts: NDArray[np.int64], ends: NDArray[np.int64],
                  delimiter: str | None) -> NDArray[np.int64]:
    """Fields per line, vectorised over the bytes in blocks of whole lines."""
    counts = np.empty(len(starts), dtype=np.int64)
    d = None if delimiter is None else np.frombuffer(delimiter.encode(), dtype=np.uint8)
    if d is not None and len(d) != 1:
        raise ValueError(f"delimiter must be one character, got {delimiter!r}")
    i = 0
    while i < len(starts):
        j = int(np.searchsorted(starts, starts[i] + BLOCK_BYTES, side="left"))
        j = max(j, i + 1)
        a, z = int(starts[i]), int(ends[j - 1])
        blk = b[a:z]
        st, en = starts[i:j] - a, ends[i:j] - a
        if d is None:
            sep = (blk == 32) | (blk == 9) | (blk == 13) | (blk == 10)
            prev = np.empty_like(sep)
            prev[0] = True
            prev[1:] = sep[:-1]
            marks = np.flatnonzero(~sep & prev)
            extra = 0
        else:
            marks = np.flatnonzero(blk == d[0])
            extra = 1
        counts[i:j] = np.searchsorted(marks, en) - np.searchsorted(marks, st) + extra
        i = j
    return counts


def _check_utf8(path: Path, raw: bytes) -> None:
    b = np.frombuffer(raw, dtype=np.uint8)
    if not any(np.any(b[a:a + BLOCK_BYTES] >= 0x80) for a in range(0, len(b), BLOCK_BYTES)):
        return
    for a in range(0, len(raw), BLOCK_BYTES):
        z = min(len(raw), a + BLOCK_BYTES + 4)
        chunk = raw[a:z]
        try:
            chunk.decode("utf-8")
        except UnicodeDecodeError as exc:
            if exc.start < BLOCK_BYTES or z == len(raw):   # not a character cut by the block
                raise InputError(path, f"byte {a + exc.start}", "not UTF-8 text") from None


def read_table(path: Path, *, delimiter: str | None, comment: str, header: bool,
               n_fields: int | None = None, drop_unterminated_last: bool = False,
               skip_lines: int = 0) -> Table:
    """Split a text pose log into header and data rows, checking the field count of each row.

    Memory: the file's bytes plus about 16 bytes per line (offsets) and bounded blocks.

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
    _check_utf8(path, raw)
    b = np.frombuffer(raw, dtype=np.uint8)
    terminated = raw.endswith(b"\n")
    starts, ends = _line_offsets(b, terminated)
    n_lines = len(starts)

    def text(i: int) -> str:
        return _decode(raw[int(starts[i]):int(ends[i])]).rstrip("\r")

    # blank lines, comments and the leading metadata lines: candidates by their first byte
    first = np.where(ends > starts, b[np.minimum(starts, max(len(b) - 1, 0))], 10) \
        if len(b) else np.full(n_lines, 10)
    odd = (first == 32) | (first == 9) | (first == 13) | (first == 10)
    if comment:
        odd |= first == ord(comment[0]) if ord(comment[0]) < 128 else True
    skip_mask = np.zeros(n_lines, dtype=bool)
    for i in np.flatnonzero(odd):
        ln = text(int(i)).strip()
        skip_mask[i] = not ln or bool(comment and ln.startswith(comment))
    skip_mask[:min(skip_lines, n_lines)] = True
    refuse_marker_only(path, [text(i) for i in range(min(64, n_lines))])
    kept = np.flatnonzero(~skip_mask).astype(np.int64)
    if not kept.size:
        raise InputError(path, None, "empty file (no data rows)")
    names: tuple[str, ...] = ()
    if header:
        names = tuple(_unquote(c) for c in _split(text(int(kept[0])), delimiter))
        kept = kept[1:]
        if not kept.size:
            raise InputError(path, None, "empty file (a header but no data rows)")
    counts = _field_counts(b, starts[kept], ends[kept], delimiter)
    if n_fields is None:
        n_fields = len(names) if names else int(counts[0])
    warnings: list[str] = []
    dropped: list[int] = []
    last_cut = not terminated and int(kept[-1]) == n_lines - 1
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
    return Table(names, raw, starts, ends, kept, tuple(warnings), tuple(dropped))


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
    k = table.kept
    first, last = int(k[0]), int(k[-1])
    # every line between the first and the last data row that is not one (comments, blanks)
    gaps = np.setdiff1d(np.arange(first, last + 1), k, assume_unique=True) - first
    # bytes of the data rows only: a view, no copy (the header and leading lines left out)
    buf = memoryview(table.raw)[int(table.starts[first]):int(table.ends[last])]
    n = len(k)
    cols: dict[int, np.ndarray] = {}
    ints = {idx for role, idx in wanted.items() if role in int_roles}
    for idx in usecols:
        cols[idx] = np.empty(n, dtype=np.int64 if idx in ints else np.float64)
    bad_col: dict[int, bool] = {}
    reader = pd.read_csv(io.BufferedReader(_Reader(buf), BLOCK_BYTES), sep=sep, header=None,
                         usecols=usecols, engine="c", keep_default_na=False, na_filter=False,
                         skip_blank_lines=False, skiprows=gaps.tolist() if gaps.size else None,
                         nrows=n, chunksize=PARSE_CHUNK_ROWS)
    row = 0
    with reader:
        for df in reader:
            m = len(df)
            for idx in usecols:
                c = df[idx]
                if idx in ints:
                    if c.dtype.kind not in "iu":
                        bad_col[idx] = True
                        continue
                elif c.dtype.kind not in "fiu":
                    bad_col[idx] = True
                    continue
                cols[idx][row:row + m] = c.to_numpy()
            row += m
    out: dict[str, np.ndarray] = {}
    for role, idx in wanted.items():
        name = table.header[idx] if table.header else f"{idx + 1}"
        label = f"column {name!r} ({role})" if table.header else f"column {name} ({role})"
        if bad_col.get(idx) or row != n:
            _raise_bad(path, table, idx, delimiter, label, integer=role in int_roles)
        vals = cols[idx]
        if role in int_roles:
            out[role] = vals
            continue
        bad = np.flatnonzero(~np.isfinite(vals))
        if bad.size:
            j = int(bad[0])
            text = _split(table.row(j), delimiter)[idx].strip()
            raise InputError(path, f"line {table.line[j]}", f"non-finite value {text!r} in {label}")
        out[role] = vals
    return out


class _Reader(io.RawIOBase):
    """A read-only file object over a memoryview (pandas reads it in blocks, no copy)."""

    def __init__(self, buf: memoryview) -> None:
        self._buf = buf
        self._pos = 0

    def readable(self) -> bool:
        return True

    def readinto(self, b: Any) -> int:
        n = min(len(b), len(self._buf) - self._pos)
        b[:n] = self._buf[self._pos:self._pos + n]
        self._pos += n
        return n


def _raise_bad(path: Path, table: Table, idx: int, delimiter: str | None, label: str,
               integer: bool) -> None:
    """Find the first bad value of a column that pandas could not convert, and raise."""
    for k in range(len(table.kept)):
        text = _split(table.row(k), delimiter)[idx].strip()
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
