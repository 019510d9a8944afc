"""Two small real stages for testing the runner: ``toy_a`` copies+uppercases input files,
``toy_b`` concatenates toy_a's outputs. Both write a real MCAP file through McapWriter.

``TOY_CALLS`` (a file path in the env) gets one line appended per actual run, so tests can
prove a cache hit does not call the stage. ``TOY_SLEEP_S`` makes ``toy_a`` slow (kill tests).
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass
from pathlib import Path

from pipeline.artifacts import McapWriter
from pipeline.errors import InputError
from pipeline.stage import Stage, Unit


def _spy(name: str) -> None:
    p = os.environ.get("TOY_CALLS")
    if p:
        with open(p, "a") as f:
            f.write(name + "\n")


@dataclass(frozen=True)
class ToyAParams:
    factor: int = 1
    suffix: str = "!"


@dataclass(frozen=True)
class ToyBParams:
    sep: str = "|"


class ToyA(Stage):
    name = "toy_a"
    params_cls = ToyAParams
    code = ("tests.toy_stages",)

    def units(self, project, params):
        out = []
        for p in sorted((project.root / "recordings").glob("*.txt")):
            n = p.stem
            out.append(Unit(n, deps=(f"recordings/{p.name}",),
                            outs=(f"outputs/toy_a/{n}.mcap",), recording_id=n))
        return out

    def run(self, unit, params, io):
        _spy(f"toy_a/{unit.unit_id}")
        text = io.dep(unit.deps[0]).read_text()
        if "BAD" in text:
            raise InputError(unit.deps[0], "line 1", "contains BAD")
        sleep = float(os.environ.get("TOY_SLEEP_S", "0"))
        with McapWriter(io.out(unit.outs[0]), meta=io.meta) as w:
            for i in range(params.factor):
                w.json("/text", {"text": text.upper() + params.suffix, "i": i}, i, "toy.Text")
                if sleep:
                    time.sleep(sleep)
        return {"chars": len(text)}


class ToyB(Stage):
    name = "toy_b"
    params_cls = ToyBParams
    code = ("tests.toy_stages",)
    upstream = ("toy_a",)

    def units(self, project, params):
        names = sorted(p.stem for p in (project.root / "recordings").glob("*.txt"))
        return [Unit("all", deps=tuple(f"outputs/toy_a/{n}.mcap" for n in names),
                     outs=("outputs/toy_b/all.mcap",), recording_id="all")]

    def run(self, unit, params, io):
        from pipeline.artifacts import McapReader

        _spy("toy_b/all")
        texts = [McapReader(io.dep(d)).json("/text")[0][1]["text"] for d in unit.deps]
        with McapWriter(io.out(unit.outs[0]), meta=io.meta) as w:
            w.json("/joined", {"text": params.sep.join(texts)}, 0, "toy.Joined")
        Path(io.out(unit.outs[0]))  # noqa: B018
        return {"n": len(texts)}


#: The registry entries of the two toy stages (``PIPELINE_STAGES``).
TOY_ENTRIES = "tests.toy_stages:ToyA,tests.toy_stages:ToyB"


def make_toy_project(tmp_path: Path, monkeypatch, toml_text: str) -> Path:
    """A project of the two toy stages with recordings ``a`` and ``b`` under ``tmp_path``:
    the registry, the spy file (``TOY_CALLS``) and ``PYTHONPATH`` set for this test."""
    monkeypatch.setenv("PIPELINE_STAGES", TOY_ENTRIES)
    monkeypatch.setenv("TOY_CALLS", str(tmp_path / "calls.txt"))
    monkeypatch.setenv("PYTHONPATH", str(Path(__file__).resolve().parents[1]))
    p = tmp_path / "proj"
    (p / "recordings").mkdir(parents=True)
    (p / "recordings" / "a.txt").write_text("hello")
    (p / "recordings" / "b.txt").write_text("world")
    (p / "pipeline.toml").write_text(toml_text)
    return p
