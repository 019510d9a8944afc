"""Logging: rich on stderr for people, JSON lines under ``outputs/logs/`` for afterwards.

Every record of a run (driver and workers) is appended to ``outputs/logs/<run_id>.jsonl`` as
one JSON object per line: ``time`` (ISO 8601 UTC), ``level``, ``stage``, ``unit``, ``logger``,
``message`` and any extra ``fields``.
"""

from __future__ import annotations

import datetime as _dt
import json
import logging
import os
from pathlib import Path
from typing import Any

_STD_ATTRS = set(vars(logging.LogRecord("", 0, "", 0, "", None, None))) | {"message", "asctime"}


class JsonLinesHandler(logging.Handler):
    """Appends one JSON object per record; each line is one ``write`` (safe across processes)."""

    def __init__(self, path: Path) -> None:
        path.parent.mkdir(parents=True, exist_ok=True)
        self._fd: int | None = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_APPEND, 0o644)
        super().__init__()  # registered for logging.shutdown only once the file is open
        self.path = path

    def emit(self, record: logging.LogRecord) -> None:
        if self._fd is None:
            return
        try:
            fields = {k: v for k, v in vars(record).items()
                      if k not in _STD_ATTRS and k not in ("stage", "unit")
                      and not k.startswith("_")}  # e.g. Ray's _ray_timestamp_ns
            obj: dict[str, Any] = {
                "time": _dt.datetime.fromtimestamp(record.created, _dt.UTC).isoformat(),
                "level": record.levelname,
                "stage": getattr(record, "stage", None),
                "unit": getattr(record, "unit", None),
                "logger": record.name,
                "message": record.getMessage(),
            }
            if fields:
                obj["fields"] = {k: _plain(v) for k, v in fields.items()}
            if record.exc_info:
                obj["traceback"] = logging.Formatter().formatException(record.exc_info)
            os.write(self._fd, (json.dumps(obj, default=str) + "\n").encode())
        except Exception:  # noqa: BLE001 - logging must never raise
            self.handleError(record)

    def close(self) -> None:
        fd = getattr(self, "_fd", None)  # None: the file could not be opened
        if fd is not None:
            try:
                os.close(fd)
            except OSError:
                pass
            self._fd = None
        super().close()


def _plain(v: Any) -> Any:
    try:
        json.dumps(v)
        return v
    except TypeError:
        return str(v)


def new_run_id() -> str:
    """A sortable run id: UTC time and pid."""
    return _dt.datetime.now(_dt.UTC).strftime("%Y%m%dT%H%M%S") + f"-{os.getpid()}"


#: Third-party loggers kept off the console unless ``-v``.
QUIET_LIBS = ("foxglove", "foxglove_py")
#: ``extra`` flag of a record the command reports itself as its one-line error (an
#: environment fault): kept in the log file, not repeated on the console.
REPORTED = "reported"


def _not_reported_elsewhere(record: logging.LogRecord) -> bool:
    return not getattr(record, REPORTED, False)


def setup(log_file: Path | None, verbose: int, console: Any | None = None) -> None:
    """Configure the ``pipeline`` and ``stages`` loggers (idempotent per process).

    Library loggers in :data:`QUIET_LIBS` (the MCAP writer reports a failed write once more
    while closing) go to the log file only, and to the console with ``-v``: the command's
    own one-line error says what went wrong.
    """
    level = logging.DEBUG if verbose >= 2 else logging.INFO if verbose == 1 else logging.WARNING
    for name in ("pipeline", "stages", *QUIET_LIBS):
        lg = logging.getLogger(name)
        for h in list(lg.handlers):
            lg.removeHandler(h)
            h.close()
        lg.setLevel(logging.DEBUG)
        lg.propagate = False
        if name in QUIET_LIBS and not verbose:
            pass
        elif console is not None:
            from rich.logging import RichHandler

            rh = RichHandler(console=console, show_path=False, rich_tracebacks=verbose > 0)
            rh.setLevel(level)
            rh.setFormatter(UnitFormatter("%(message)s"))
            rh.addFilter(_not_reported_elsewhere)
            lg.addHandler(rh)
        else:
            sh = logging.StreamHandler()
            sh.setLevel(level)
            sh.setFormatter(UnitFormatter("%(levelname)s %(message)s"))
            sh.addFilter(_not_reported_elsewhere)
            lg.addHandler(sh)
        if log_file is not None:
            jh = JsonLinesHandler(log_file)
            jh.setLevel(logging.DEBUG)
            lg.addHandler(jh)


class UnitFormatter(logging.Formatter):
    """Console format that names the unit a record comes from (``plan/wall_l1/sclerp: ...``),
    so the same warning from two units is told apart; records without a unit name their
    logger instead."""

    def format(self, record: logging.LogRecord) -> str:
        stage, unit = getattr(record, "stage", None), getattr(record, "unit", None)
        who = f"{stage}/{unit}" if stage and unit else record.name
        saved = record.msg, record.args
        record.msg, record.args = f"{who}: {record.getMessage()}", None
        try:
            return super().format(record)
        finally:
            record.msg, record.args = saved


class _UnitAdapter(logging.LoggerAdapter):
    """Adds ``stage`` and ``unit`` to every record and keeps the caller's ``extra`` fields."""

    def process(self, msg: Any, kwargs: Any) -> tuple[Any, Any]:
        kwargs["extra"] = {**(kwargs.get("extra") or {}), **(self.extra or {})}
        return msg, kwargs


def unit_logger(stage: str, unit: str) -> logging.LoggerAdapter:
    """A logger whose records carry ``stage`` and ``unit`` (``extra=`` adds fields)."""
    return _UnitAdapter(logging.getLogger(f"stages.{stage}"), {"stage": stage, "unit": unit})
