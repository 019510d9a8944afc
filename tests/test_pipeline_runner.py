"""The runner, cache and CLI on two small real stages (tests/toy_stages.py)."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from click.testing import CliRunner

from pipeline import runner
from pipeline.cli import cli
from pipeline.errors import ProjectBusyError

TOY = "tests.toy_stages:ToyA,tests.toy_stages:ToyB"
ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture
def proj(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    from tests.toy_stages import make_toy_project

    return make_toy_project(
        tmp_path, monkeypatch,
        '[project]\ndefault_suite = "default"\n[stages.toy_a]\nfactor = 2\n'
        '[suites.default]\nactivities = []\n')


def calls(proj: Path) -> list[str]:
    f = proj.parent / "calls.txt"
    return f.read_text().split() if f.exists() else []


def invoke(proj: Path, *args: str):
    return CliRunner().invoke(cli, ["--root", str(proj), *args], catch_exceptions=False)


def test_second_run_calls_no_stage(proj: Path) -> None:
    r = invoke(proj, "run", "all")
    assert r.exit_code == 0, r.output
    assert sorted(calls(proj)) == ["toy_a/a", "toy_a/b", "toy_b/all"]
    r = invoke(proj, "run", "all", "--json")
    assert r.exit_code == 0
    out = json.loads(r.stdout)
    assert out["ran"] == [] and len(out["up_to_date"]) == 3
    assert len(calls(proj)) == 3  # the spy: no stage function ran


def test_manifests_identical_across_runs_except_stats(proj: Path) -> None:
    invoke(proj, "run", "all")
    m1 = {p: json.loads(p.read_text()) for p in (proj / "manifests").rglob("*.json")}
    invoke(proj, "run", "all", "--force")
    m2 = {p: json.loads(p.read_text()) for p in (proj / "manifests").rglob("*.json")}
    assert m1.keys() == m2.keys()
    for p in m1:
        m1[p].pop("stats")
        m2[p].pop("stats")
        assert m1[p] == m2[p]


def test_parameter_change_reruns_reader_and_downstream_only(proj: Path) -> None:
    invoke(proj, "run", "all")
    n0 = len(calls(proj))
    cfg = proj / "pipeline.toml"
    cfg.write_text(cfg.read_text() + '[stages.toy_b]\nsep = "+"\n')
    st = json.loads(invoke(proj, "status", "--json").stdout)
    stale = {r["unit"]: r["reasons"] for r in st if r["stale"]}
    assert list(stale) == ["toy_b/all"]
    assert "parameter toy_b.sep changed" in stale["toy_b/all"][0]
    invoke(proj, "run", "all")
    assert calls(proj)[n0:] == ["toy_b/all"]


def test_input_change_and_code_change_explained(proj: Path, tmp_path: Path) -> None:
    invoke(proj, "run", "all")
    (proj / "recordings" / "a.txt").write_text("changed")
    st = {r["unit"]: r for r in json.loads(invoke(proj, "status", "--json").stdout)}
    assert st["toy_a/a"]["reasons"] == ["input recordings/a.txt changed"]
    assert not st["toy_a/b"]["stale"]
    # toy_b runs only if toy_a/a's new output differs: pending, not (yet) stale
    assert not st["toy_b/all"]["stale"] and st["toy_b/all"]["state"] == "pending"
    # code change: a manifest recorded with a different code file hash
    invoke(proj, "run", "all")
    m = proj / "manifests" / "toy_a" / "b.json"
    data = json.loads(m.read_text())
    k = next(iter(data["code"]))
    data["code"][k] = "0" * 64
    m.write_text(json.dumps(data))
    st = {r["unit"]: r for r in json.loads(invoke(proj, "status", "--json").stdout)}
    assert st["toy_a/b"]["reasons"][0].startswith("code changed: ")


def test_tampered_output_verify_and_rerun(proj: Path) -> None:
    invoke(proj, "run", "all")
    assert invoke(proj, "verify").exit_code == 0
    f = proj / "outputs" / "toy_a" / "a.mcap"
    data = bytearray(f.read_bytes())
    data[-20] ^= 0xFF  # same size, different content
    f.write_bytes(bytes(data))
    r = invoke(proj, "verify")
    assert r.exit_code == 1 and "modified" in r.output
    st = {r["unit"]: r for r in json.loads(invoke(proj, "status", "--json").stdout)}
    assert any("modified" in s for s in st["toy_a/a"]["reasons"])
    invoke(proj, "run", "all")
    assert invoke(proj, "verify").exit_code == 0
    (proj / "outputs" / "toy_b" / "all.mcap").unlink()
    r = invoke(proj, "verify")
    assert r.exit_code == 1 and "missing" in r.output


def test_corrupt_manifest_is_a_miss(proj: Path) -> None:
    invoke(proj, "run", "all")
    m = proj / "manifests" / "toy_a" / "a.json"
    m.write_text("{ not json")
    st = {r["unit"]: r for r in json.loads(invoke(proj, "status", "--json").stdout)}
    assert st["toy_a/a"]["stale"]
    n0 = len(calls(proj))
    invoke(proj, "run", "all")
    assert calls(proj)[n0:] == ["toy_a/a"]  # b's output is byte-identical: b stays fresh


def test_bad_input_one_line_exit_2_no_manifest(proj: Path) -> None:
    (proj / "recordings" / "c.txt").write_text("BAD data")
    r = CliRunner().invoke(cli, ["--root", str(proj), "run", "all"])
    assert r.exit_code == 2
    assert "recordings/c.txt: line 1: contains BAD" in r.output
    assert not (proj / "manifests" / "toy_a" / "c.json").exists()
    assert not (proj / "outputs" / "toy_a" / "c.mcap").exists()
    assert not list((proj / "outputs").rglob("*.tmp-*"))
    assert (proj / "manifests" / "toy_a" / "a.json").exists()  # the others still ran


def test_unknown_config_key_is_an_error(proj: Path) -> None:
    cfg = proj / "pipeline.toml"
    cfg.write_text(cfg.read_text().replace("factor = 2", "factr = 2"))
    r = CliRunner().invoke(cli, ["--root", str(proj), "run", "all"])
    assert r.exit_code == 2
    assert "unknown key 'factr'" in r.output
    assert len(r.output.strip().splitlines()) == 1


def test_lock_refuses_second_writer(proj: Path) -> None:
    with runner.project_lock(proj):
        r = CliRunner().invoke(cli, ["--root", str(proj), "run", "all"])
        assert r.exit_code == 2
        assert "another pipeline run holds" in r.output
        with pytest.raises(ProjectBusyError):
            runner.run(proj, ["all"])
    assert invoke(proj, "run", "all").exit_code == 0


def test_dry_run_and_show(proj: Path) -> None:
    r = invoke(proj, "run", "all", "--dry-run")
    assert "3 to run" in r.output and calls(proj) == []
    invoke(proj, "run", "all")
    info = json.loads(invoke(proj, "show", str(proj / "outputs/toy_a/a.mcap"), "--json").stdout)
    assert info["channels"][0]["topic"] == "/text"
    assert info["metadata"]["pipeline"]["stage"] == "toy_a"


def test_parallel_jobs_same_bytes(proj: Path) -> None:
    invoke(proj, "run", "all")
    h1 = {p.name: p.read_bytes() for p in (proj / "outputs").rglob("*.mcap")}
    r = invoke(proj, "run", "all", "--force", "-j", "2")
    assert r.exit_code == 0, r.output
    h2 = {p.name: p.read_bytes() for p in (proj / "outputs").rglob("*.mcap")}
    assert h1 == h2


@pytest.mark.slow
def test_sigkill_mid_run_then_recover(proj: Path) -> None:
    """Kill real runs at several moments; each unit is complete with manifest or absent."""
    env = dict(os.environ, TOY_SLEEP_S="0.15")
    cfg = proj / "pipeline.toml"
    cfg.write_text(cfg.read_text().replace("factor = 2", "factor = 4"))
    for delay in (0.3, 0.9, 1.5, 2.2):
        p = subprocess.Popen([sys.executable, "-m", "pipeline.cli", "--root", str(proj),
                              "run", "all"], env=env, stdout=subprocess.DEVNULL,
                             stderr=subprocess.DEVNULL)
        time.sleep(delay)
        p.send_signal(signal.SIGKILL)
        p.wait()
        for m in (proj / "manifests").rglob("*.json"):
            data = json.loads(m.read_text())  # never a half-written manifest
            for rel, rec in data["outs"].items():
                from pipeline.cache import sha256_file

                assert sha256_file(proj / rel) == rec["sha256"]
    r = subprocess.run([sys.executable, "-m", "pipeline.cli", "--root", str(proj), "run",
                        "all"], env=env, capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    assert invoke(proj, "verify").exit_code == 0
    assert not list(proj.rglob("*.tmp-*"))
