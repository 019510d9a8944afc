"""Errors the pipeline turns into one line on stderr and a non-zero exit code.

Exceptions are for bad input and bugs; expected robotics failures (an unreachable brick, a
joint-limit stop) are data in the outputs, never exceptions.
"""

from __future__ import annotations

from pathlib import Path

#: Exit code for user errors (bad input, bad config, a busy project).
EXIT_USER_ERROR = 2


class PipelineError(Exception):
    """A user-facing error: the CLI prints ``str(err)`` on one line and exits with code 2."""

    exit_code = EXIT_USER_ERROR


class InputError(PipelineError):
    """Bad input data: names the file, the place in it and the problem.

    Example:
        >>> str(InputError("rec/poses.csv", "line 12", "NaN in column qx"))
        'rec/poses.csv: line 12: NaN in column qx'
    """

    def __init__(self, file: str | Path, where: str | None, problem: str) -> None:
        self.file = str(file)
        self.where = where
        self.problem = problem
        parts = [self.file] + ([where] if where else []) + [problem]
        super().__init__(": ".join(parts))


class ConfigError(InputError):
    """The configuration file is invalid (unknown key, wrong type, missing reference): bad
    input like any other, so either one message or, like :class:`InputError`, the file, the
    place in it and the problem (``pipeline.config.table_error``).

    Example:
        >>> str(ConfigError("pipeline.toml", "[layouts.w]", "unknown key 'x'"))
        "pipeline.toml: [layouts.w]: unknown key 'x'"
        >>> str(ConfigError("unknown suite 'x'"))
        "unknown suite 'x'"
    """

    def __init__(self, file_or_message: str | Path, where: str | None = None,
                 problem: str | None = None) -> None:
        if problem is None:  # one message that names what it needs to
            PipelineError.__init__(self, str(file_or_message))
            self.file, self.where, self.problem = None, where, str(file_or_message)
        else:
            super().__init__(file_or_message, where, problem)


class ProjectBusyError(PipelineError):
    """Another ``pipeline run`` holds the project lock."""


#: Exit code for environment faults (read-only or full disk, permission denied).
EXIT_ENVIRONMENT = 1


class EnvironmentFaultError(PipelineError):
    """The machine refused an operation (read-only file system, no space, permission): one
    line naming the path and the problem; exit code :data:`EXIT_ENVIRONMENT`."""

    exit_code = EXIT_ENVIRONMENT


def _size(n: int) -> str:
    for unit in ("B", "KiB", "MiB", "GiB"):
        if n < 1024 or unit == "GiB":
            return f"{n} {unit}" if unit == "B" else f"{n:.1f} {unit}"
        n /= 1024  # type: ignore[assignment]
    return f"{n} B"  # pragma: no cover


def free_bytes(path: str | Path) -> int | None:
    """Bytes available to this user on the file system holding ``path`` (or its nearest
    existing parent); None if unknown."""
    import os

    p = Path(path)
    while not p.exists() and p != p.parent:
        p = p.parent
    try:
        st = os.statvfs(p)
    except OSError:
        return None
    return st.f_bavail * st.f_frsize


def no_space_message(path: str | Path, needed_bytes: int | None = None) -> str:
    """``"<path>: no space left on device (12 KiB free, 3.1 MiB needed)"``."""
    free = free_bytes(path)
    bits = [f"{_size(free)} free" if free is not None else ""]
    if needed_bytes:
        bits.append(f"{_size(needed_bytes)} needed")
    detail = ", ".join(b for b in bits if b)
    return f"{path}: no space left on device" + (f" ({detail})" if detail else "")


def os_fault(exc: OSError, path: str | Path | None = None,
             needed_bytes: int | None = None) -> EnvironmentFaultError:
    """One-line :class:`EnvironmentFaultError` for an ``OSError``: the path and the problem.

    Example:
        >>> import errno
        >>> str(os_fault(OSError(errno.EROFS, "Read-only file system", "/p/outputs/x")))
        '/p/outputs/x: read-only file system'
    """
    import errno

    where = path if path is not None else (exc.filename or "?")
    if exc.errno in (errno.ENOSPC, errno.EDQUOT):
        return EnvironmentFaultError(no_space_message(where, needed_bytes))
    problem = {errno.EROFS: "read-only file system", errno.EACCES: "permission denied",
               errno.EPERM: "operation not permitted"}.get(exc.errno or -1)
    if problem is None:
        problem = (exc.strerror or type(exc).__name__).lower()
    return EnvironmentFaultError(f"{where}: {problem}")
