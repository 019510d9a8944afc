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


class ConfigError(PipelineError):
    """The configuration file is invalid (unknown key, wrong type, missing reference)."""


class ProjectBusyError(PipelineError):
    """Another ``pipeline run`` holds the project lock."""


class UnitFailedError(PipelineError):
    """One or more units failed; their errors were reported individually."""
