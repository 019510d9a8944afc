"""The stage registry: adding a stage is one package under ``stages/`` and one line here
(one more in :data:`COMMANDS` when it brings a command of its own).

Entries are ``"module:Class"`` strings, imported on first use so ``pipeline --help`` stays
instant (stage shells keep heavy imports inside their functions).
"""

from __future__ import annotations

import functools
import importlib
import os

from pipeline.stage import Stage

#: Stages in dependency order.
STAGES: tuple[str, ...] = (
    "stages.ingest.stage:IngestStage",
    "stages.segment.stage:SegmentStage",
    "stages.instances.stage:InstancesStage",
    "stages.plan.stage:PlanStage",
    "stages.simulate.stage:SimulateStage",
    "stages.report.stage:ReportStage",
)


#: Commands that stages bring to the ``pipeline`` CLI (``"module:click_command"``): the
#: pipeline package names no stage; these modules are small click shells.
COMMANDS: tuple[str, ...] = (
    "stages.ingest.cli:ingest_cmd",
    "stages.report.cli:audit_cmd",
    "stages.record.cli:record_cmd",
)


#: Developer hook: a comma-separated list of entries replacing :data:`STAGES` (tests use it
#: to run the real runner on small stages of their own).
ENV_OVERRIDE = "PIPELINE_STAGES"


def entries() -> tuple[str, ...]:
    env = os.environ.get(ENV_OVERRIDE)
    return tuple(e.strip() for e in env.split(",") if e.strip()) if env else STAGES


def load_stages() -> tuple[Stage, ...]:
    """The registered stages (see :data:`ENV_OVERRIDE`)."""
    return _load(entries())


@functools.cache
def _load(entries: tuple[str, ...]) -> tuple[Stage, ...]:
    """Instantiate the registered stages, checking names are unique and upstreams known."""
    out: list[Stage] = []
    for entry in entries:
        mod_name, cls_name = entry.split(":")
        cls = getattr(importlib.import_module(mod_name), cls_name)
        out.append(cls())
    names = [s.name for s in out]
    if len(set(names)) != len(names):
        raise RuntimeError(f"duplicate stage names in registry: {names}")
    for s in out:
        for u in s.upstream:
            if u not in names[: names.index(s.name)]:
                raise RuntimeError(f"stage {s.name!r}: upstream {u!r} is not registered before it")
    return tuple(out)
