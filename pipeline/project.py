"""The project as stages see it: the parsed ``pipeline.toml``, the selected suite, the
parameters of every registered stage. The public API for code that needs a loaded project
without running anything (``pipeline audit``, ``pipeline params``, the runner)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from pipeline import config
from pipeline.errors import ConfigError
from pipeline.registry import load_stages
from pipeline.stage import Project


def load_project(root: Path, suite: str | None = None, robustness_k: int | None = None
                 ) -> tuple[Project, dict[str, Any]]:
    """Parse the config and build each stage's Params (unknown stage sections are errors).

    ``robustness_k`` overrides the suite's ``robustness_k`` (perturbed copies per activity).
    """
    cfg = config.load(root)
    suite_name, activities = config.select_suite(cfg, suite, robustness_k)
    stages = load_stages()
    names = {s.name for s in stages}
    for sec in cfg.get("stages", {}):
        if sec not in names:
            raise ConfigError(f"{root / config.CONFIG_NAME}: [stages.{sec}] is not a stage; "
                              f"stages: {sorted(names)}")
    params = {
        s.name: config.build_params(s.params_cls, cfg.get("stages", {}).get(s.name),
                                    f"{config.CONFIG_NAME}: [stages.{s.name}]")
        for s in stages
    }
    config.check_recordings(root, suite_name, activities)
    project = Project(root=root, config=cfg, suite=suite_name, activities=activities)
    return project, params

