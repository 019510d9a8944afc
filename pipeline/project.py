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



# ----------------------------------------------------------------------------- parameters
#: Units from a key's name (the project puts units in names); the docstring's ``[...]`` wins.
_UNIT_SUFFIXES = (("_radps2", "rad/s^2"), ("_mps2", "m/s^2"), ("_radps", "rad/s"),
                  ("_mps", "m/s"), ("_m_s", "m/s"), ("_rad", "rad"), ("_deg", "deg"),
                  ("_nm", "N m"), ("_kg", "kg"), ("_hz", "Hz"), ("_mb", "MB"), ("_m", "m"),
                  ("_s", "s"), ("_n", "N"))


def field_docs(params_cls: type) -> dict[str, str]:
    """``{field: text}`` from a dataclass's Google docstring (``Attributes:`` / ``Args:``),
    continuation lines joined.

    >>> from dataclasses import dataclass
    >>> @dataclass
    ... class P:
    ...     '''Doc.
    ...
    ...     Attributes:
    ...         a_m: a length
    ...             over two lines [m].
    ...     '''
    ...     a_m: float = 1.0
    >>> field_docs(P)
    {'a_m': 'a length over two lines [m].'}
    """
    import re

    out: dict[str, str] = {}
    key, indent = None, None
    for line in (params_cls.__doc__ or "").splitlines():
        m = re.match(r"^(\s*)(\w+): (.*)$", line)
        if m and (indent is None or len(m.group(1)) == indent):
            if m.group(2) not in ("Attributes", "Args"):
                key, indent = m.group(2), len(m.group(1))
                out[key] = m.group(3).strip()
                continue
        if key is not None and line.strip() and indent is not None \
                and len(line) - len(line.lstrip()) > indent:
            out[key] += " " + line.strip()
        elif not line.strip():
            continue
        else:
            key = None
    return out


def unit_of(name: str, doc: str) -> str:
    """A parameter's unit: the docstring's trailing ``[unit]``, else from its name's suffix.

    >>> unit_of("max_gap_s", ""), unit_of("beta", "RMRC gain"), unit_of("x", "a length [m].")
    ('s', '', 'm')
    """
    import re

    m = re.search(r"\[([^\]]+)\]\.?\s*$", doc) or re.search(r"\[([^\]]{1,10})\]", doc)
    if m:
        return m.group(1)
    return next((u for suf, u in _UNIT_SUFFIXES if name.endswith(suf)), "")


def effective_params(project: Project, params: dict[str, Any],
                     stage: str | None = None) -> list[dict[str, Any]]:
    """Every effective parameter of every stage (or of ``stage``), one row each: ``stage``,
    ``key`` (dotted for nested tables, e.g. ``rmrc.eps_in_rad``), ``value``, ``source``
    (``default``, ``pipeline.toml``, or ``suite <name>`` when activities of the selected suite
    set the key themselves, with their values), ``unit`` and ``doc``."""
    import dataclasses

    names = [s.name for s in load_stages()]
    if stage is not None and stage not in names:
        raise ConfigError(f"unknown stage {stage!r}; stages: {', '.join(names)}")
    tables = project.config.get("stages", {})
    rows: list[dict[str, Any]] = []

    def walk(st: str, obj: Any, table: dict[str, Any], prefix: str) -> None:
        docs = field_docs(type(obj))
        for f in dataclasses.fields(obj):
            v = getattr(obj, f.name)
            key = prefix + f.name
            if dataclasses.is_dataclass(v):
                walk(st, v, dict(table.get(f.name, {})), key + ".")
                continue
            src = "pipeline.toml" if f.name in table else "default"
            per_act = sorted({repr(a[f.name]) for a in project.activities if f.name in a}) \
                if not prefix else []
            if per_act:
                src = f"suite {project.suite} ({', '.join(per_act)} in some activities)"
            doc = docs.get(f.name, "")
            rows.append({"stage": st, "key": key, "value": v, "source": src,
                         "unit": unit_of(f.name, doc), "doc": doc})

    for st in names:
        if (stage is None or st == stage) and dataclasses.is_dataclass(params[st]):
            walk(st, params[st], dict(tables.get(st, {})), "")
    return rows
