"""``pipeline run --executor ray`` on a real local Ray instance (2 CPUs) and the toy stages.

One Ray instance serves the module (starting one takes ~6 s); the RayExecutor uses it as is.
The last test lets the CLI start (and stop) its own instance, as a user's run does.
"""

from __future__ import annotations

import json
import operator
import os
import shutil
import socket
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest
from click.testing import CliRunner

from pipeline import cache, runner
from pipeline.cli import cli
from pipeline.errors import PipelineError
from tests.toy_stages import ToyA

ROOT = Path(__file__).resolve().parents[1]
TOY = "tests.toy_stages:ToyA,tests.toy_stages:ToyB"
CRASHY = "tests.test_ray_executor:CrashyA,tests.toy_stages:ToyB"
#: A stage module installed twice: the driver imports copy A, the Ray workers copy B.
RTOY = textwrap.dedent("""\
    from tests.toy_stages import ToyA

    class RToy(ToyA):
        code = ("rtoy",)
    # checkout {which}
""")


class CrashyA(ToyA):
    """``toy_a`` whose worker process dies (``os._exit``) on a recording ``CRASH <marker>``
    while the marker file exists: a worker lost mid-task, which a rerun then gets past."""

    code = ("tests.toy_stages", "tests.test_ray_executor")

    def run(self, unit, params, io):
        words = io.dep(unit.deps[0]).read_text().split()
        if words[:1] == ["CRASH"] and Path(words[1]).exists():
            os._exit(1)
        return super().run(unit, params, io)


# ----------------------------------------------------------------------------- fixtures
@pytest.fixture(scope="module")
def ray_local(tmp_path_factory: pytest.TempPathFactory):
    """A local Ray instance with 2 CPUs whose workers import this checkout (and rtoy copy B)."""
    ray = pytest.importorskip("ray")
    checkouts = tmp_path_factory.mktemp("checkouts")
    for which in "AB":
        (checkouts / which).mkdir()
        (checkouts / which / "rtoy.py").write_text(RTOY.format(which=which))
    old = os.environ.get("PYTHONPATH")
    os.environ["PYTHONPATH"] = os.pathsep.join([str(ROOT), str(checkouts / "B")])
    try:  # workers inherit the environment of the raylet started here
        ray.init(address="local", num_cpus=2, include_dashboard=False,
                 logging_level="WARNING")
    finally:
        if old is None:
            os.environ.pop("PYTHONPATH")
        else:
            os.environ["PYTHONPATH"] = old
    yield checkouts
    ray.shutdown()


@pytest.fixture
def proj(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    monkeypatch.setenv("PIPELINE_STAGES", TOY)
    monkeypatch.setenv("PYTHONPATH", str(ROOT))
    p = tmp_path / "proj"
    (p / "recordings").mkdir(parents=True)
    (p / "recordings" / "a.txt").write_text("hello")
    (p / "recordings" / "b.txt").write_text("world")
    (p / "pipeline.toml").write_text(
        '[project]\ndefault_suite = "default"\n[stages.toy_a]\nfactor = 2\n'
        '[suites.default]\nactivities = []\n')
    return p


def invoke(proj: Path, *args: str):
    return CliRunner().invoke(cli, ["--root", str(proj), *args])


def mcaps(proj: Path) -> dict[str, bytes]:
    return {p.relative_to(proj).as_posix(): p.read_bytes()
            for p in sorted((proj / "outputs").rglob("*.mcap"))}


def manifests(proj: Path) -> dict[str, dict]:
    out = {}
    for p in sorted((proj / "manifests").rglob("*.json")):
        m = json.loads(p.read_text())
        m.pop("stats")
        out[p.relative_to(proj).as_posix()] = m
    return out


def no_temporaries(proj: Path) -> bool:
    return not [p for p in proj.rglob(f"*{runner.TMP_MARK}*")]


# ----------------------------------------------------------------------------- tests
@pytest.mark.slow  # the module's Ray instance takes 6-20 s to start
def test_ray_outputs_byte_identical_to_local(proj: Path, ray_local: Path) -> None:
    assert invoke(proj, "run", "all").exit_code == 0
    local_mcaps, local_manifests = mcaps(proj), manifests(proj)
    assert len(local_mcaps) == 3
    shutil.rmtree(proj / "outputs")
    shutil.rmtree(proj / "manifests")

    r = invoke(proj, "run", "all", "--executor", "ray", "-j", "2", "--json")
    assert r.exit_code == 0, r.output
    assert sorted(u["unit"] for u in json.loads(r.stdout)["ran"]) == [
        "toy_a/a", "toy_a/b", "toy_b/all"]
    assert mcaps(proj) == local_mcaps
    assert manifests(proj) == local_manifests
    assert no_temporaries(proj)
    assert invoke(proj, "verify").exit_code == 0

    # cache decisions stay on the driver: nothing is stale, so no task is sent
    r = invoke(proj, "run", "all", "--executor", "ray", "--json")
    assert r.exit_code == 0, r.output
    out = json.loads(r.stdout)
    assert out["ran"] == [] and len(out["up_to_date"]) == 3


@pytest.mark.slow  # the module's Ray instance takes 6-20 s to start
def test_ray_task_error_reported_per_unit(proj: Path, ray_local: Path) -> None:
    (proj / "recordings" / "c.txt").write_text("BAD data")
    r = invoke(proj, "run", "all", "--executor", "ray", "-j", "2")
    assert r.exit_code == 2, r.output
    assert "FAILED toy_a/c" in r.output
    assert "recordings/c.txt: line 1: contains BAD" in r.output
    assert "skipped toy_b/all (upstream failed)" in r.output
    for n in "ab":  # the others completed
        assert (proj / "manifests" / "toy_a" / f"{n}.json").exists()
        assert (proj / "outputs" / "toy_a" / f"{n}.mcap").exists()
    assert not (proj / "manifests" / "toy_a" / "c.json").exists()
    assert not (proj / "outputs" / "toy_a" / "c.mcap").exists()
    assert no_temporaries(proj)
    # the worker's log records came back into the run log
    records = [json.loads(line) for f in (proj / "outputs" / "logs").glob("*.jsonl")
               for line in f.read_text().splitlines()]
    worker = [x for x in records if x["unit"] == "c" and x["level"] == "ERROR"]
    assert worker and "contains BAD" in worker[0]["message"]


@pytest.mark.slow  # the module's Ray instance takes 6-20 s to start
def test_ray_worker_death_leaves_no_manifest_and_rerun_finishes(
        proj: Path, ray_local: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("PIPELINE_STAGES", CRASHY)
    marker = proj.parent / "crash-now"
    marker.write_text("")
    (proj / "recordings" / "c.txt").write_text(f"CRASH {marker}")
    r = invoke(proj, "run", "all", "--executor", "ray", "--json")
    assert r.exit_code == 1, r.output
    ran = {u["unit"]: u for u in json.loads(r.stdout)["ran"]}
    assert ran["toy_a/a"]["ok"] and ran["toy_a/b"]["ok"]
    assert not ran["toy_a/c"]["ok"]
    assert "worker died" in ran["toy_a/c"]["error"]
    assert json.loads(r.stdout)["skipped_upstream_failed"] == ["toy_b/all"]
    assert not (proj / "manifests" / "toy_a" / "c.json").exists()
    assert not (proj / "outputs" / "toy_a" / "c.mcap").exists()
    assert no_temporaries(proj)

    marker.unlink()
    r = invoke(proj, "run", "all", "--executor", "ray", "--json")
    assert r.exit_code == 0, r.output
    out = json.loads(r.stdout)
    assert sorted(u["unit"] for u in out["ran"]) == ["toy_a/c", "toy_b/all"]
    assert sorted(out["up_to_date"]) == ["toy_a/a", "toy_a/b"]
    assert invoke(proj, "verify").exit_code == 0


@pytest.mark.slow  # the module's Ray instance takes 6-20 s to start
def test_ray_worker_with_other_code_is_a_one_line_error(
        proj: Path, ray_local: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.syspath_prepend(str(ray_local / "A"))  # the driver's checkout; workers have B
    monkeypatch.setenv("PIPELINE_STAGES", "rtoy:RToy")
    r = invoke(proj, "run", "all", "--executor", "ray", "--json")
    assert r.exit_code == 2, r.output
    errors = [u["error"] for u in json.loads(r.stdout)["ran"]]
    assert len(errors) == 2
    for e in errors:
        assert e.startswith("worker code differs from the driver's: install the same commit "
                            "on every node (node ")
        assert "code hash" in e and "\n" not in e
    assert not (proj / "manifests").exists() or not list((proj / "manifests").rglob("*.json"))
    assert not list((proj / "outputs").rglob("*.mcap"))


@pytest.mark.slow  # the module's Ray instance takes 6-20 s to start
def test_generic_submit_returns_value_or_raises(ray_local: Path) -> None:
    from pipeline.ray_executor import RayExecutor, _failure

    ex = RayExecutor(jobs=2)
    try:
        assert ex.submit(operator.add, 2, 3).result(timeout=60) == 5
        with pytest.raises(ZeroDivisionError) as raised:
            ex.submit(operator.truediv, 1, 0).result(timeout=60)
        # the same real Ray exception, met by a unit, becomes that unit's one-line error
        res = _failure("toy_a/x", raised.value)
        assert not res.ok and res.node_id == "toy_a/x"
        assert res.error == "the Ray task raised ZeroDivisionError: division by zero"
    finally:
        ex.shutdown()
    import ray

    assert ray.is_initialized()  # an instance it did not start is left running


def test_code_fingerprint_ignores_install_path_not_content(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    pytest.importorskip("ray")
    import importlib

    from pipeline.ray_executor import code_fingerprint

    def checkout(name: str, sub_core: str) -> Path:
        pkg = tmp_path / name / "fp_pkg"
        (pkg / "sub").mkdir(parents=True)
        (pkg / "__init__.py").write_text("")
        (pkg / "core.py").write_text("X = 1\n")
        (pkg / "sub" / "__init__.py").write_text("")
        (pkg / "sub" / "core.py").write_text(sub_core)  # same file name as ../core.py
        return tmp_path / name

    prints = []
    for name, text in (("a", "Y = 2\n"), ("b", "Y = 2\n"), ("c", "Y = 3\n")):
        path = checkout(name, text)
        with monkeypatch.context() as m:
            m.syspath_prepend(str(path))
            importlib.invalidate_caches()
            prints.append(code_fingerprint(["fp_pkg"]))
    assert prints[0] == prints[1]  # same commit at two places
    assert prints[0] != prints[2]  # a change in the nested core.py is seen


def test_without_ray_says_how_to_install(proj: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(sys.modules, "ray", None)  # import ray -> ImportError
    monkeypatch.delitem(sys.modules, "pipeline.ray_executor", raising=False)
    with pytest.raises(PipelineError, match=r"pip install -e '\.\[ray\]'"):
        runner.make_executor("ray", 2)
    r = invoke(proj, "run", "all", "--executor", "ray")
    assert r.exit_code == 2
    lines = r.output.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(
        "error: --executor ray needs Ray: pip install -e '.[ray]' (")


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_unreachable_address_fails_fast(proj: Path) -> None:
    pytest.importorskip("ray")
    addr = f"127.0.0.1:{_free_port()}"
    r = subprocess.run([sys.executable, "-m", "pipeline.cli", "--root", str(proj), "run", "all",
                        "--executor", "ray", "--address", addr], capture_output=True,
                       text=True, timeout=60, env=dict(os.environ))
    assert r.returncode == 2, r.stderr
    assert f"error: cannot reach the Ray cluster at {addr}" in r.stderr
    assert not (proj / "manifests").exists()


@pytest.mark.slow
def test_cli_own_local_ray_killed_mid_run_then_finishes(proj: Path, ray_local: Path) -> None:
    """The user's path: no cluster, so the run starts a local instance. SIGKILL the driver
    once a unit is committed: every manifest matches its outputs; the next run finishes."""
    pytest.importorskip("ray")
    for n in "cd":
        (proj / "recordings" / f"{n}.txt").write_text(f"more {n}")
    assert invoke(proj, "run", "all").exit_code == 0
    local, local_manifests = mcaps(proj), manifests(proj)
    shutil.rmtree(proj / "outputs")
    shutil.rmtree(proj / "manifests")
    env = dict(os.environ, PYTHONPATH=str(ROOT), TOY_SLEEP_S="0.4")
    env.pop("RAY_ADDRESS", None)
    cmd = [sys.executable, "-m", "pipeline.cli", "--root", str(proj), "run", "all",
           "--executor", "ray", "-j", "2"]
    p = subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.monotonic() + 90
    while not list((proj / "manifests").rglob("*.json")) and time.monotonic() < deadline:
        time.sleep(0.05)
    p.kill()
    p.wait()
    done = list((proj / "manifests").rglob("*.json"))
    assert done and not (proj / "manifests" / "toy_b" / "all.json").exists()
    for m in done:
        for rel, rec in json.loads(m.read_text())["outs"].items():
            assert cache.sha256_file(proj / rel) == rec["sha256"]

    r = invoke(proj, "run", "all", "--executor", "ray", "--json")  # on the module's instance
    assert r.exit_code == 0, r.output
    out = json.loads(r.stdout)
    assert "toy_b/all" in [u["unit"] for u in out["ran"]]
    assert len(out["ran"]) + len(out["up_to_date"]) == 5 and out["up_to_date"]
    assert mcaps(proj) == local
    assert manifests(proj) == local_manifests
    assert no_temporaries(proj)
