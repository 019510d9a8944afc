"""One source of every default: the stages' Params dataclasses. pipeline.toml holds only what
the project changes; ``pipeline params`` shows every effective value with its source; the
joint margin is one parameter ([stages.plan.rmrc] eps_in_rad) that the instances stage uses."""

from __future__ import annotations

import dataclasses
import json
import tomllib
from pathlib import Path

from click.testing import CliRunner

from pipeline.cli import cli
from pipeline.config import build_params
from pipeline.registry import load_stages

ROOT = Path(__file__).resolve().parents[1]


def _restated_defaults(cls: type, table: dict, where: str) -> list[str]:
    out = []
    default = cls()
    for key, value in table.items():
        d = getattr(default, key)
        if isinstance(value, dict) and dataclasses.is_dataclass(d):
            out += _restated_defaults(type(d), value, f"{where}.{key}")
        elif getattr(build_params(cls, {key: value}, where), key) == d:
            out.append(f"{where}.{key} = {value!r}")
    return out


def test_pipeline_toml_restates_no_default() -> None:
    cfg = tomllib.loads((ROOT / "pipeline.toml").read_text())
    stages = {s.name: s.params_cls for s in load_stages()}
    restated = [r for name, table in cfg["stages"].items()
                for r in _restated_defaults(stages[name], table, f"[stages.{name}]")]
    assert restated == [], "equal to the dataclass default, delete from pipeline.toml: " + \
        ", ".join(restated)


def _project(tmp_path: Path) -> Path:
    (tmp_path / "pipeline.toml").write_text('''
[project]
default_suite = "s"
[stages.plan]
approach_distance_m = 0.12
[stages.plan.rmrc]
eps_in_rad = 0.15
[layouts.l]
kind = "brick"
shape = "straight"
courses = 1
bricks_per_course = 2
start = { x = 0.4, y = 0.3, z = 0.0254, yaw_deg = 0.0 }
pile = { pose = { x = 0.47, y = -0.08, z = 0.0254, yaw_deg = 0.0 }, rows = 1, cols = 2 }
[suites.s]
[[suites.s.activities]]
name = "a"
recording = "r"
layout = "l"
planners = ["sclerp_sew"]
failure_policy = "skip"
''')
    return tmp_path


def test_params_lists_every_value_with_its_source_and_unit(tmp_path: Path) -> None:
    root = _project(tmp_path)
    r = CliRunner().invoke(cli, ["--root", str(root), "params", "plan", "--json"])
    assert r.exit_code == 0, r.output
    rows = {row["key"]: row for row in json.loads(r.output)}
    from stages.plan.params import Params

    def keys(obj: object, prefix: str = "") -> set[str]:
        out: set[str] = set()
        for f in dataclasses.fields(obj):
            v = getattr(obj, f.name)
            out |= keys(v, f"{prefix}{f.name}.") if dataclasses.is_dataclass(v) \
                else {prefix + f.name}
        return out

    assert set(rows) == keys(Params())
    assert rows["approach_distance_m"] | {"doc": ""} == {
        "stage": "plan", "key": "approach_distance_m", "value": 0.12,
        "source": "pipeline.toml", "unit": "m", "doc": ""}
    assert rows["rmrc.eps_in_rad"]["value"] == 0.15
    assert rows["rmrc.eps_in_rad"]["source"] == "pipeline.toml"
    assert rows["rmrc.eps_in_rad"]["unit"] == "rad"
    assert rows["rmrc.beta"]["source"] == "default" and rows["rmrc.beta"]["doc"]
    assert rows["failure_policy"]["source"].startswith("suite s ('skip'")
    assert all(row["doc"] for row in rows.values()), "a field without documentation"
    changed = CliRunner().invoke(cli, ["--root", str(root), "params", "--changed"])
    assert changed.exit_code == 0, changed.output
    assert "plan.approach_distance_m = 0.12 [m]  (pipeline.toml)" in changed.output
    assert "ingest." not in changed.output
    bad = CliRunner().invoke(cli, ["--root", str(root), "params", "nope"])
    assert bad.exit_code == 2 and "unknown stage 'nope'" in bad.output


def test_the_instances_stage_judges_reach_with_the_planners_margin(tmp_path: Path) -> None:
    from pipeline.project import load_project
    from stages.instances.stage import InstancesStage

    project, params = load_project(_project(tmp_path))
    (unit,) = InstancesStage().units(project, params["instances"])
    assert unit.spec["joint_margin_rad"] == 0.15
    assert not hasattr(params["instances"], "joint_margin_rad")
