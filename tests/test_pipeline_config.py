"""Config validation and Params building."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import pytest

from pipeline import config
from pipeline.errors import ConfigError


@dataclass(frozen=True)
class P:
    a: float = 1.0
    n: int = 2
    mode: str = "fast"
    pair: tuple[float, float] = (0.0, 1.0)
    flag: bool = False
    opt: float | None = None


def test_build_params_types_and_unknown_keys() -> None:
    p = config.build_params(P, {"a": 3, "pair": [1, 2], "opt": 0.5}, "[stages.x]")
    assert p == P(a=3.0, pair=(1.0, 2.0), opt=0.5)
    with pytest.raises(ConfigError, match=r"\[stages.x\]: unknown key 'b'"):
        config.build_params(P, {"b": 1}, "[stages.x]")
    with pytest.raises(ConfigError, match="expected an integer"):
        config.build_params(P, {"n": 1.5}, "[stages.x]")
    with pytest.raises(ConfigError, match="expected true/false"):
        config.build_params(P, {"flag": 1}, "[stages.x]")
    with pytest.raises(ConfigError, match="expected 2 values"):
        config.build_params(P, {"pair": [1]}, "[stages.x]")


def _write(tmp_path: Path, text: str) -> Path:
    (tmp_path / "pipeline.toml").write_text(text)
    return tmp_path


def test_suite_matrix_expands(tmp_path: Path) -> None:
    root = _write(tmp_path, """
[layouts.l1]
kind = "wall"
[layouts.l2]
kind = "wall"
[suites.s]
[[suites.s.matrix]]
recordings = ["d1", "d2"]
layouts = ["l1", "l2"]
planners = ["a", "b"]
table_rows = ["Demo 1", "Demo 2"]
table_columns = ["Layout 1", "Layout 2"]
""")
    cfg = config.load(root)
    name, acts = config.select_suite(cfg, "s")
    assert name == "s" and [a["name"] for a in acts] == ["l1-d1", "l2-d1", "l1-d2", "l2-d2"]
    assert acts[1]["table"] == {"row": "Demo 1", "column": "Layout 2"}


@pytest.mark.parametrize("text,match", [
    ("[nope]\n", "unknown key 'nope'"),
    ("[suites.s]\nactivities = [{name='a', recording='r', layout='zz', planners=['p']}]\n",
     "unknown layout 'zz'"),
    ("[layouts.l]\n[suites.s]\nactivities = [{name='a', recording='r', layout='l'}]\n",
     "missing key 'planners'"),
    ("[layouts.l]\n[suites.s]\nactivities = [{name='a', recording='r', layout='l', "
     "planners=['p'], colour='red'}]\n", "unknown key 'colour'"),
    ("[project\n", "pipeline.toml"),
])
def test_bad_configs(tmp_path: Path, text: str, match: str) -> None:
    root = _write(tmp_path, text)
    with pytest.raises(ConfigError, match=match):
        config.load(root)


def test_unknown_suite(tmp_path: Path) -> None:
    cfg = config.load(_write(tmp_path, "[suites.a]\n"))
    with pytest.raises(ConfigError, match="unknown suite 'b'"):
        config.select_suite(cfg, "b")


def test_one_path_for_every_table(tmp_path: Path) -> None:
    """The file's own sections and a stage's table ([layouts.<name>]) raise the same one-line
    error, naming the file, the table and the problem, through the same readers."""
    from pipeline.errors import InputError
    from stages.instances.params import Params, parse_layout

    (tmp_path / "pipeline.toml").write_text("[project]\ncolour = 1\n")
    with pytest.raises(ConfigError) as own:
        config.load(tmp_path)
    with pytest.raises(ConfigError) as layout:
        parse_layout("w", {"shape": "straight", "colour": 1}, Params())
    for err, where in ((own.value, "[project]"), (layout.value, "[layouts.w]")):
        assert isinstance(err, InputError) and "\n" not in str(err)
        assert f"pipeline.toml: {where}: unknown key 'colour'; allowed: [" in str(err)
    with pytest.raises(ConfigError, match=r"^pipeline.toml: \[layouts.w\]: courses must be >= 1"):
        parse_layout("w", {"shape": "straight", "courses": 0}, Params())
