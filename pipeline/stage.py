"""The stage protocol: what a stage declares and what the runner hands it.

A stage is a package under ``stages/`` with a pure core and a thin I/O shell. The shell
subclasses :class:`Stage` and is registered once in :mod:`pipeline.registry`.
"""

from __future__ import annotations

import contextlib
import logging
from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, ClassVar


@dataclass(frozen=True)
class Unit:
    """One unit of work of a stage.

    Attributes:
        unit_id: e.g. ``"brick_demo_1"`` or ``"wall_l1_brick1/sclerp_sew"``.
        deps: project-relative files the unit reads; their content hashes enter the cache key.
        outs: project-relative files the unit writes (the runner renames them into place).
        spec: JSON-able unit settings (part of the cache key), e.g. the activity definition.
        recording_id: Rerun recording id; stages of one chain share it so views merge.
    """

    unit_id: str
    deps: tuple[str, ...]
    outs: tuple[str, ...]
    spec: Mapping[str, Any] = field(default_factory=dict)
    recording_id: str = ""


@dataclass(frozen=True)
class Project:
    """The project a run works on.

    Attributes:
        root: project root (holds ``pipeline.toml``).
        config: the parsed configuration (validated).
        suite: name of the selected experiment suite.
        activities: the selected suite's activities (list of dicts, validated).
    """

    root: Path
    config: Mapping[str, Any]
    suite: str
    activities: tuple[Mapping[str, Any], ...]

    def path(self, rel: str) -> Path:
        """Absolute path of a project-relative path."""
        return self.root / rel


class Progress:
    """A progress handle: ``advance()`` once per unit of work (not in inner loops),
    ``note(text)`` for a short state shown beside the count (e.g. ``"sim 42.1 s"``)."""

    def __init__(self, callback: Any = None, note: Any = None) -> None:
        self._callback = callback
        self._note = note

    def advance(self, n: int = 1) -> None:
        if self._callback is not None:
            self._callback(n)

    def note(self, text: str) -> None:
        if self._note is not None:
            self._note(text)


class UnitIO:
    """What a stage's ``run`` gets to read and write files.

    ``dep(rel)`` is the absolute path of a dependency; ``out(rel)`` a temporary path to write
    an output to (renamed into place when ``run`` returns; the manifest is written last).
    """

    def __init__(
        self,
        project: Project,
        unit: Unit,
        meta: Mapping[str, str],
        tmp_outs: Mapping[str, Path],
        log: logging.Logger | logging.LoggerAdapter,
        progress_factory: Any = None,
    ) -> None:
        self.project = project
        self.unit = unit
        self.meta = dict(meta)
        self._tmp_outs = dict(tmp_outs)
        self.log = log
        self._progress_factory = progress_factory

    def dep(self, rel: str) -> Path:
        """Absolute path of a declared dependency."""
        if rel not in self.unit.deps:
            raise KeyError(f"{rel!r} is not a declared dependency of {self.unit.unit_id}")
        return self.project.path(rel)

    def out(self, rel: str) -> Path:
        """Temporary path for a declared output."""
        try:
            return self._tmp_outs[rel]
        except KeyError:
            raise KeyError(
                f"{rel!r} is not a declared output of {self.unit.unit_id}; "
                f"declared: {sorted(self._tmp_outs)}"
            ) from None

    @contextlib.contextmanager
    def progress(self, total: int, description: str) -> Iterator[Progress]:
        """Progress of long work inside a unit, shown in the run's live view and its
        no-terminal log (:mod:`pipeline.progress`); a no-op when the runner gives none."""
        if self._progress_factory is None:
            yield Progress()
        else:
            with self._progress_factory(total, description) as p:
                yield p


class Stage:
    """Base class of a stage shell. Subclasses set the class attributes and two methods."""

    #: Stage name, also the config section ``[stages.<name>]`` and ``outputs/<name>/``.
    name: ClassVar[str] = ""
    #: Frozen dataclass of the stage's parameters.
    params_cls: ClassVar[type] = object
    #: Extra packages/modules hashed whole into the stage's code hash. The hash always covers
    #: the import closure of the shell's module (:func:`pipeline.cache.stage_code_hashes`);
    #: list here only code the stage loads without an ``import`` statement.
    code: ClassVar[tuple[str, ...]] = ()
    #: Names of the stages whose outputs this stage reads.
    upstream: ClassVar[tuple[str, ...]] = ()

    def validate(self, project: Project, params: Any) -> None:
        """Check the parts of the configuration this stage reads (cheap; no heavy imports).

        Called for every stage before any unit is evaluated, run or deleted (also by
        ``status`` and ``run --dry-run``), so a bad table fails before anything changes.

        Raises:
            PipelineError: ``ConfigError`` / ``InputError`` naming the table and key.
        """

    def units(self, project: Project, params: Any) -> list[Unit]:
        """The units of work for this project (cheap: no heavy imports, no file reads)."""
        raise NotImplementedError

    def run(self, unit: Unit, params: Any, io: UnitIO) -> Mapping[str, Any]:
        """Do the work of one unit; return a small JSON-able summary."""
        raise NotImplementedError

    def viewer_env(self) -> Mapping[str, str]:
        """Environment variables the Rerun viewer needs to show this stage's recordings
        (e.g. where robot meshes are); cheap, no heavy imports. Default: none."""
        return {}

    def focus_layout(self, root: Path, activity: str, planner: str
                     ) -> tuple[object | None, float | None]:
        """For ``pipeline view --at``: this stage's own Rerun blueprint of ``activity/planner``
        and the last time on its timeline (a plan stopped by its failure ends there), each
        None when unknown. Default: (None, None)."""
        return None, None

    def summarize(self, path: Path) -> Mapping[str, Any] | None:
        """Optional stage-specific table for ``pipeline show`` (None = generic summary only)."""
        return None
