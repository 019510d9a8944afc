"""Fault injection for the runner, cache and CLI (issue 16): each test breaks one thing for
real (an edited module, a killed driver, a malformed manifest, a read-only or full file
system, a bad value) and checks the pipeline says so in one line and stays consistent.

Read-only and full file systems are real: a private mount namespace (``unshare -rm``) with a
read-only bind mount or a tiny tmpfs over a project folder; where the kernel refuses user
namespaces those tests skip, naming the reason.
"""

from __future__ import annotations

import contextlib
import json
import os
import re
import shlex
import shutil
import signal
import subprocess
import sys
import tempfile
import textwrap
import time
from pathlib import Path

import pytest
from click.testing import CliRunner

from pipeline import cache
from pipeline.cli import cli

ROOT = Path(__file__).resolve().parents[1]
TOY = "tests.toy_stages:ToyA,tests.toy_stages:ToyB"
TOY_TOML = ('[project]\ndefault_suite = "default"\n[stages.toy_a]\nfactor = 2\n'
            '[suites.default]\nactivities = []\n')


# ----------------------------------------------------------------------------- helpers
@pytest.fixture
def proj(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    """A project of the two toy stages with two recordings."""
    from tests.toy_stages import make_toy_project

    return make_toy_project(tmp_path, monkeypatch, TOY_TOML)


def invoke(proj: Path, *args: str):
    return CliRunner().invoke(cli, ["--root", str(proj), *args])


def status(proj: Path) -> dict[str, dict]:
    r = invoke(proj, "status", "--json")
    assert r.exit_code == 0, r.output
    return {row["unit"]: row for row in json.loads(r.stdout)}


def cli_run(proj: Path, *args: str, env: dict | None = None, timeout: float = 120
            ) -> subprocess.CompletedProcess:
    """``pipeline --root proj ARGS`` in a fresh interpreter (edited code really runs)."""
    return subprocess.run([sys.executable, "-m", "pipeline", "--root", str(proj), *args],
                          env=env or dict(os.environ), capture_output=True, text=True,
                          timeout=timeout)


def ran(out: subprocess.CompletedProcess) -> set[str]:
    assert out.returncode == 0, out.stderr
    return {r["unit"] for r in json.loads(out.stdout)["ran"]}


def snapshot(proj: Path) -> dict[str, bytes]:
    """Every file under manifests/ and outputs/ (but the logs, the lock's pid, the hash cache)."""
    out = {}
    for top in ("manifests", "outputs"):
        for f in sorted((proj / top).rglob("*")):
            rel = f.relative_to(proj).as_posix()
            if f.is_file() and "/logs/" not in rel and not rel.endswith(
                    (".hashcache.json", ".pipeline.lock")):
                out[rel] = f.read_bytes()
    return out


def one_line_error(text: str) -> str:
    """The one error line of stderr (the per-unit progress lines a run prints without a
    terminal, ``[k/n] ok|FAILED unit (s)``, are not errors)."""
    lines = [ln for ln in text.strip().splitlines()
             if ln.strip() and not re.match(r"\[\d+/\d+\] ", ln)]
    assert len(lines) == 1, text
    assert "Traceback" not in text
    return lines[0]


def _unshare_ok() -> str:
    """'' when private mount namespaces work here, else why not."""
    if not sys.platform.startswith("linux") or shutil.which("unshare") is None:
        return "needs Linux and unshare(1)"
    r = subprocess.run(["unshare", "-rm", "sh", "-c", "mount -t tmpfs -o size=4k none /mnt"],
                       capture_output=True, text=True)
    return "" if r.returncode == 0 else f"unshare -rm refused: {r.stderr.strip()}"


def in_mount_ns(setup: str, proj: Path, *args: str) -> subprocess.CompletedProcess:
    """Run ``pipeline ARGS`` after the shell ``setup`` (mounts) in a private mount namespace."""
    why = _unshare_ok()
    if why:
        pytest.skip(f"real read-only / full file systems need a mount namespace: {why}")
    cmd = " ".join(shlex.quote(c) for c in (sys.executable, "-m", "pipeline", "--root",
                                           str(proj), *args))
    return subprocess.run(["unshare", "-rm", "sh", "-c", f"set -e; {setup}; exec {cmd}"],
                          capture_output=True, text=True, timeout=120, env=dict(os.environ))


# ----------------------------------------------------------------------------- item 1
CLOSURE_PKG = {
    "__init__.py": "",
    "a_helper.py": "def shout(text):\n    return text.upper() + '!'\n",
    "b_helper.py": "SEP = '|'\n",
    "stage_a.py": textwrap.dedent('''\
        """Stage A: one unit per recording; imports its helper lazily, inside run()."""
        from pipeline.artifacts import McapWriter
        from pipeline.stage import Stage, Unit


        class A(Stage):
            name = "a"

            def units(self, project, params):
                return [Unit(p.stem, deps=(f"recordings/{p.name}",),
                             outs=(f"outputs/a/{p.stem}.mcap",))
                        for p in sorted((project.root / "recordings").glob("*.txt"))]

            def run(self, unit, params, io):
                from closure_pkg.a_helper import shout

                with McapWriter(io.out(unit.outs[0]), meta=io.meta) as w:
                    w.json("/t", {"t": shout(io.dep(unit.deps[0]).read_text())}, 0, "t.T")
                return {}
        '''),
    "stage_b.py": textwrap.dedent('''\
        """Stage B: joins A's outputs with its helper's separator."""
        from pipeline.artifacts import McapReader, McapWriter
        from pipeline.stage import Stage, Unit

        from . import b_helper


        class B(Stage):
            name = "b"
            upstream = ("a",)

            def units(self, project, params):
                names = sorted(p.stem for p in (project.root / "recordings").glob("*.txt"))
                return [Unit("all", deps=tuple(f"outputs/a/{n}.mcap" for n in names),
                             outs=("outputs/b/all.mcap",))]

            def run(self, unit, params, io):
                texts = [McapReader(io.dep(d)).json("/t")[0][1]["t"] for d in unit.deps]
                with McapWriter(io.out(unit.outs[0]), meta=io.meta) as w:
                    w.json("/j", {"j": b_helper.SEP.join(texts)}, 0, "t.J")
                return {}
        '''),
    "stage_c.py": textwrap.dedent('''\
        """Stage C: independent of A, B and their helpers."""
        from pipeline.artifacts import McapWriter
        from pipeline.stage import Stage, Unit


        class C(Stage):
            name = "c"

            def units(self, project, params):
                return [Unit("only", deps=(), outs=("outputs/c/only.mcap",))]

            def run(self, unit, params, io):
                with McapWriter(io.out(unit.outs[0]), meta=io.meta) as w:
                    w.json("/c", {"c": 1}, 0, "t.C")
                return {}
        '''),
}


@pytest.fixture
def closure_proj(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    pkg = tmp_path / "code" / "closure_pkg"
    pkg.mkdir(parents=True)
    for name, text in CLOSURE_PKG.items():
        (pkg / name).write_text(text)
    monkeypatch.syspath_prepend(str(tmp_path / "code"))
    monkeypatch.setenv("PYTHONPATH", os.pathsep.join([str(tmp_path / "code"), str(ROOT)]))
    monkeypatch.setenv("PIPELINE_STAGES", ",".join(
        f"closure_pkg.stage_{c.lower()}:{c}" for c in "ABC"))
    p = tmp_path / "proj"
    (p / "recordings").mkdir(parents=True)
    (p / "recordings" / "x.txt").write_text("hello")
    (p / "recordings" / "y.txt").write_text("world")
    (p / "pipeline.toml").write_text('[suites.default]\nactivities = []\n')
    return p


def test_real_stages_hash_their_whole_import_closure() -> None:
    """The modules the issue found missing are in the computed code of each stage."""
    from pipeline.registry import STAGES, _load

    code = {s.name: set(cache.stage_code_hashes(s)) for s in _load(STAGES)}
    assert {"stages/ingest/io.py", "stages/ingest/model.py"} <= code["segment"]
    assert {"stages/common/activity.py", "stages/segment/io.py",
            "stages/segment/model.py"} <= code["plan"]
    assert {"stages/common/activity.py", "stages/plan/io.py", "stages/simulate/io.py",
            "stages/common/robot.py", "stages/common/sew.py"} <= code["report"]
    for name, files in code.items():
        assert "pipeline/artifacts.py" in files, name  # the MCAP writer shapes every byte
        assert "pipeline/runner.py" not in files, name  # orchestration is not followed
    assert "stages/simulate/world.py" not in code["segment"]  # and nothing beyond the closure


def test_edit_makes_exactly_the_importers_stale_and_comment_edit_stops_there(
        closure_proj: Path) -> None:
    p, pkg = closure_proj, closure_proj.parent / "code" / "closure_pkg"
    assert ran(cli_run(p, "run", "all", "--json")) == {"a/x", "a/y", "b/all", "c/only"}
    a_bytes = (p / "outputs/a/x.mcap").read_bytes()
    assert "closure_pkg/a_helper.py" in json.loads((p / "manifests/a/x.json").read_text())["code"]
    assert b"code_hash" not in a_bytes  # provenance lives in the manifest only

    # B's own module's import: only B is stale
    (pkg / "b_helper.py").write_text("SEP = '+'\n")
    st = status(p)
    assert {u for u, s in st.items() if s["state"] != "up-to-date"} == {"b/all"}
    assert st["b/all"]["reasons"] == ["code changed: closure_pkg/b_helper.py"]
    assert ran(cli_run(p, "run", "all", "--json")) == {"b/all"}

    # a real change of A's lazily imported helper: A stale, B pending, both rerun
    (pkg / "a_helper.py").write_text("def shout(text):\n    return text.upper() + '?'\n")
    st = status(p)
    assert {u for u, s in st.items() if s["stale"]} == {"a/x", "a/y"}
    assert st["b/all"]["state"] == "pending" and st["c/only"]["state"] == "up-to-date"
    assert ran(cli_run(p, "run", "all", "--json")) == {"a/x", "a/y", "b/all"}
    a_bytes = (p / "outputs/a/x.mcap").read_bytes()

    # a comment-only edit: A reruns, its bytes are unchanged, B stays up to date
    (pkg / "a_helper.py").write_text("# a comment\n" + (pkg / "a_helper.py").read_text())
    st = status(p)
    assert {u for u, s in st.items() if s["stale"]} == {"a/x", "a/y"}
    out = cli_run(p, "run", "all", "--json")
    assert ran(out) == {"a/x", "a/y"}
    assert set(json.loads(out.stdout)["up_to_date"]) == {"b/all", "c/only"}
    assert (p / "outputs/a/x.mcap").read_bytes() == a_bytes
    assert not [u for u, s in status(p).items() if s["state"] != "up-to-date"]


# ----------------------------------------------------------------------------- item 3
def _descendants(pid: int) -> set[int]:
    """Live descendants of ``pid`` (from /proc)."""
    children: dict[int, list[int]] = {}
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                ppid = int((d / "stat").read_text().rsplit(")", 1)[1].split()[1])
            except (OSError, IndexError, ValueError):
                continue
            children.setdefault(ppid, []).append(int(d.name))
    out: set[int] = set()
    stack = [pid]
    while stack:
        for c in children.get(stack.pop(), []):
            if c not in out:
                out.add(c)
                stack.append(c)
    return out


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except (OSError, IndexError):
        return False
    return state != "Z"


@pytest.mark.slow
@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc (Linux)")
def test_killing_only_the_driver_kills_its_workers(proj: Path) -> None:
    env = dict(os.environ, TOY_SLEEP_S="1.0")
    (proj / "pipeline.toml").write_text(TOY_TOML.replace("factor = 2", "factor = 30"))
    driver = subprocess.Popen([sys.executable, "-m", "pipeline", "--root", str(proj), "run",
                               "all", "-j", "2"], env=env, stdout=subprocess.DEVNULL,
                              stderr=subprocess.DEVNULL, start_new_session=True)
    try:
        deadline = time.monotonic() + 60
        while not list((proj / "outputs" / "toy_a").glob("*.tmp-*")):  # units are running
            assert driver.poll() is None and time.monotonic() < deadline
            time.sleep(0.1)
        workers = _descendants(driver.pid)
        assert len(workers) >= 2  # two pool workers (and the resource tracker)
        driver.send_signal(signal.SIGKILL)  # the driver only: not its process group
        driver.wait()
        deadline = time.monotonic() + 5
        while [w for w in workers if _alive(w)] and time.monotonic() < deadline:
            time.sleep(0.05)
        assert not [w for w in workers if _alive(w)], "workers outlived the driver"
    finally:
        with contextlib.suppress(ProcessLookupError, PermissionError):
            os.killpg(driver.pid, signal.SIGKILL)
    # the next run cleans the killed run's temporaries; nothing writes new ones afterwards
    fast = {k: v for k, v in env.items() if k != "TOY_SLEEP_S"}
    assert cli_run(proj, "run", "all", env=fast).returncode == 0
    time.sleep(1.5)  # longer than a toy record's sleep: a surviving worker would write now
    assert not list(proj.rglob("*.tmp-*"))
    assert invoke(proj, "verify").exit_code == 0


@pytest.mark.slow  # a local Ray instance takes 6-30 s to start
@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc (Linux)")
def test_killing_only_the_driver_stops_its_local_ray_instance(proj: Path) -> None:
    pytest.importorskip("ray")
    env = dict(os.environ, TOY_SLEEP_S="1.0")
    (proj / "pipeline.toml").write_text(TOY_TOML.replace("factor = 2", "factor = 60"))
    driver = subprocess.Popen([sys.executable, "-m", "pipeline", "--root", str(proj), "run",
                               "all", "--executor", "ray", "-j", "2"], env=env,
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                              start_new_session=True)
    try:
        deadline = time.monotonic() + 180
        while not [q for q in _descendants(driver.pid) if b"ray::pipeline:" in _cmdline(q)]:
            assert driver.poll() is None and time.monotonic() < deadline
            time.sleep(0.2)
        while not list(Path(tempfile.gettempdir()).glob(f"pipeline-unit-{driver.pid}-*")):
            assert driver.poll() is None and time.monotonic() < deadline  # tasks computing
            time.sleep(0.2)
        time.sleep(1.0)  # the sentinel samples the process tree twice a second
        ray_procs = _descendants(driver.pid)
        driver.send_signal(signal.SIGKILL)
        driver.wait()
        deadline = time.monotonic() + 10
        while [q for q in ray_procs if _alive(q)] and time.monotonic() < deadline:
            time.sleep(0.1)
        left = [_cmdline(q)[:60] for q in ray_procs if _alive(q)]
        assert not left, f"Ray processes outlived the driver: {left}"
    finally:
        with contextlib.suppress(ProcessLookupError, PermissionError):
            os.killpg(driver.pid, signal.SIGKILL)
    assert not list(proj.rglob("*.tmp-*"))  # the driver writes temporaries only on results
    roots = list(Path(tempfile.gettempdir()).glob(f"pipeline-unit-{driver.pid}-*"))
    assert not roots, f"the killed tasks' temporary roots remain: {roots}"


def _cmdline(pid: int) -> bytes:
    try:
        return Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ")
    except OSError:
        return b""


# ----------------------------------------------------------------------------- item 4
MALFORMED = {
    "stats is a string": lambda m: {**m, "stats": "x"},
    "an output without sha256": lambda m: {**m, "outs": {k: {"size": v["size"]}
                                                         for k, v in m["outs"].items()}},
    "size not an integer": lambda m: {**m, "outs": {k: {**v, "size": "12"}
                                                    for k, v in m["outs"].items()}},
    "deps a list": lambda m: {**m, "deps": []},
    "a JSON list": lambda m: [m],
    "no key": lambda m: {k: v for k, v in m.items() if k != "key"},
}


@pytest.mark.parametrize("case", sorted(MALFORMED))
def test_malformed_manifest_is_a_logged_miss_everywhere(proj: Path, case: str) -> None:
    assert invoke(proj, "run", "all").exit_code == 0
    mpath = proj / "manifests" / "toy_a" / "a.json"
    bad = json.dumps(MALFORMED[case](json.loads(mpath.read_text())))
    mpath.write_text(bad)
    st = status(proj)
    assert st["toy_a/a"]["stale"] and st["toy_a/a"]["reasons"][0].startswith("no manifest")
    assert mpath.read_text() == bad  # status only reads
    r = invoke(proj, "verify")
    assert r.exit_code == 1 and "corrupt" in r.output and "Traceback" not in r.output
    r = invoke(proj, "run", "all", "--json")
    assert r.exit_code == 0, r.output
    assert [x["unit"] for x in json.loads(r.stdout)["ran"]] == ["toy_a/a"]
    assert invoke(proj, "verify").exit_code == 0


def test_status_stale_set_is_what_run_runs(proj: Path) -> None:
    assert invoke(proj, "run", "all").exit_code == 0
    m = proj / "manifests" / "toy_a" / "a.json"
    m.write_text(json.dumps({**json.loads(m.read_text()), "stats": "x"}))
    (proj / "outputs" / "toy_a" / "b.mcap").unlink()
    st = status(proj)
    stale = {u for u, s in st.items() if s["stale"]}
    assert stale == {"toy_a/a", "toy_a/b"} and st["toy_b/all"]["state"] == "pending"
    dry = json.loads(invoke(proj, "run", "all", "--dry-run", "--json").stdout)
    assert set(dry["would_run"]) == stale and dry["may_run"] == ["toy_b/all"]
    r = invoke(proj, "run", "all", "--json")
    assert {x["unit"] for x in json.loads(r.stdout)["ran"]} == stale  # toy_b: same bytes


# ----------------------------------------------------------------------------- item 5
@pytest.mark.parametrize("args, option", [
    (("run", "all", "-j", "0"), "-j/--jobs"),
    (("run", "all", "-j", "-3"), "-j/--jobs"),
    (("run", "all", "--wait", "-5"), "--wait"),
    (("run", "all", "--wait", "nan"), "--wait"),
    (("view", "--timeline", "sim_time", "--at", "1e300"), "--at"),
    (("view", "--timeline", "sim_time", "--at", "-1"), "--at"),
    (("view", "--timeline", "sim_time", "--at", "inf"), "--at"),
])
def test_cli_values_range_checked(proj: Path, args: tuple[str, ...], option: str) -> None:
    r = invoke(proj, *args)
    assert r.exit_code == 2
    line = one_line_error(r.output)
    assert line.startswith(f"error: {option}:") and "out of range" in line
    assert not (proj / "outputs").exists() and not (proj / "manifests").exists()


def test_bad_layout_or_recording_refused_before_anything_changes(
        proj: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("PIPELINE_STAGES", TOY + ",stages.ingest.stage:IngestStage,"
                       "stages.segment.stage:SegmentStage,stages.instances.stage:InstancesStage")
    assert invoke(proj, "run", "all").exit_code == 0
    before = snapshot(proj)
    cfg = proj / "pipeline.toml"
    layout = ('[layouts.w]\nkind = "brick"\nshape = "straight"\ncourses = 1\n'
              'bricks_per_course = 2\nstart = { x = 0.4, y = 0.3, z = 0.0254, yaw_deg = 0.0 }\n'
              'pile = { pose = { x = 0.4, y = -0.1, z = 0.0254, yaw_deg = 0.0 }, '
              'rows = 1, cols = 2 }\n')
    base = TOY_TOML.replace("[suites.default]\nactivities = []\n", "")
    no_acts = "[suites.default]\nactivities = []\n"
    act = ('[[suites.default.activities]]\nname = "w1"\nrecording = "c"\nlayout = "w"\n'
           'planners = ["sclerp"]\n')
    for bad, expect in (
            (layout.replace("courses = 1", "coursse = 1") + no_acts, "'coursse'"),
            (layout.replace("courses = 1", 'courses = "one"') + no_acts, "courses"),
            (layout + act, "recording 'c'")):
        cfg.write_text(base + bad)
        for args in (("run", "all", "--force"), ("run", "all", "--dry-run"), ("status",)):
            r = invoke(proj, *args)
            assert r.exit_code == 2, (args, r.output)
            line = one_line_error(r.output)
            assert expect in line and "pipeline.toml" in line, line
        assert snapshot(proj) == before  # nothing deleted, nothing written


@pytest.fixture
def ran_once(proj: Path) -> Path:
    assert invoke(proj, "run", "all").exit_code == 0
    return proj


@pytest.mark.parametrize("folder", ["outputs", "manifests"])
def test_read_only_folder_is_one_line_and_nothing_changes(ran_once: Path, folder: str) -> None:
    p = ran_once
    before = snapshot(p)
    d = p / folder
    r = in_mount_ns(f"mount --bind {shlex.quote(str(d))} {shlex.quote(str(d))}; "
                    f"mount -o remount,bind,ro {shlex.quote(str(d))}", p, "run", "all", "--force")
    assert r.returncode != 0
    line = one_line_error(r.stderr)
    assert str(d) in line and "read-only file system" in line, line
    assert snapshot(p) == before
    assert invoke(p, "verify").exit_code == 0


def test_full_disk_for_outputs_says_no_space_and_the_size_needed(ran_once: Path) -> None:
    p = ran_once
    d = p / "outputs" / "toy_a"
    size_last = json.loads((p / "manifests/toy_a/a.json").read_text())["outs"][
        "outputs/toy_a/a.mcap"]["size"]  # toy_a/a is the first unit to fail
    q = shlex.quote(str(d))
    r = in_mount_ns(f"mount -t tmpfs -o size=8k none {q}; "
                    f"dd if=/dev/zero of={q}/fill bs=4k count=4 2>/dev/null || true",
                    p, "run", "all", "--force")
    assert r.returncode == 1, r.stderr
    line = one_line_error(r.stderr)
    assert f"{d}: no space left on device" in line and "needed" in line, line
    assert f"{size_last} B needed" in line or "KiB needed" in line
    # outside the namespace: the unit that failed has no manifest, the rest verifies
    assert not (p / "manifests/toy_a/a.json").exists()
    assert not list(p.rglob("*.tmp-*"))
    assert invoke(p, "verify").exit_code == 0
    assert invoke(p, "run", "all").exit_code == 0 and invoke(p, "verify").exit_code == 0


def test_full_disk_for_a_manifest_leaves_the_unit_a_miss(ran_once: Path) -> None:
    p = ran_once
    d = p / "manifests" / "toy_b"
    q = shlex.quote(str(d))
    r = in_mount_ns(f"mount -t tmpfs -o size=4k none {q}; "
                    f"dd if=/dev/zero of={q}/fill bs=4k count=2 2>/dev/null || true",
                    p, "run", "all", "--force")
    assert r.returncode == 1, r.stderr
    line = one_line_error(r.stderr)
    assert "no space left on device" in line and str(d) in line, line
    assert not list(p.rglob("*.tmp-*"))
    assert invoke(p, "verify").exit_code == 0
    assert invoke(p, "run", "all").exit_code == 0 and invoke(p, "verify").exit_code == 0


@pytest.mark.skipif(os.geteuid() == 0, reason="as root, file modes do not refuse writes "
                    "(the read-only tests above use a real read-only mount instead)")
def test_permission_denied_is_one_line_and_nothing_changes(ran_once: Path) -> None:
    p = ran_once
    before = snapshot(p)
    d = p / "manifests" / "toy_a"
    d.chmod(0o555)
    try:
        r = cli_run(p, "run", "all", "--force")
    finally:
        d.chmod(0o755)
    assert r.returncode == 1
    line = one_line_error(r.stderr)
    assert str(d) in line and "permission denied" in line, line
    assert snapshot(p) == before


def test_os_error_messages_name_path_and_problem() -> None:
    import errno

    from pipeline.errors import EnvironmentFaultError, os_fault

    e = os_fault(PermissionError(errno.EACCES, "Permission denied", "/p/manifests/x.json"))
    assert isinstance(e, EnvironmentFaultError) and e.exit_code != 0
    assert str(e) == "/p/manifests/x.json: permission denied"
    e = os_fault(OSError(errno.ENOSPC, "No space left on device", "/"), needed_bytes=3 << 20)
    assert str(e).startswith("/: no space left on device (") and "3.0 MiB needed" in str(e)


# ----------------------------------------------------------------------------- item 6
def test_wall_clock_summary_goes_to_stats_and_timing_names_are_leaves(
        proj: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    parts = cache.KeyParts("s", "u", {}, {}, {}, {}, {})
    m1 = cache.build_manifest(parts, {"o/x.mcap": ("0" * 64, 1)},
                              {"n": 1, "stats": {"real_time_factor": 14.2}}, 1.0)
    m2 = cache.build_manifest(parts, {"o/x.mcap": ("0" * 64, 1)},
                              {"n": 1, "stats": {"real_time_factor": 9.7}}, 2.0)
    assert m1["summary"] == {"n": 1} and m1["stats"]["stats"] == {"real_time_factor": 14.2}
    assert {k: v for k, v in m1.items() if k != "stats"} == \
        {k: v for k, v in m2.items() if k != "stats"}
    assert cache.manifest_problem(m1) is None
    from stages.report.stage import FIGURES, TABLES, TIMING

    assert all(cache.is_leaf(f"outputs/report/s/{n}") for n in TIMING)
    assert not any(cache.is_leaf(f"outputs/report/s/{n}") for n in (*FIGURES, *TABLES)
                   if not n.endswith(".rrd"))


# ----------------------------------------------------------------------------- item 7, 8
def _rrd_project(proj: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    """The toy project plus the instances stage on a one-brick layout in a second suite."""
    monkeypatch.setenv("PIPELINE_STAGES", "stages.ingest.stage:IngestStage,"
                       "stages.segment.stage:SegmentStage,stages.instances.stage:InstancesStage")
    (proj / "pipeline.toml").write_text(
        '[project]\ndefault_suite = "default"\n[suites.default]\nactivities = []\n'
        '[stages.instances]\nfeasibility = false\n'
        '[suites.other]\n[[suites.other.activities]]\nname = "tiny"\nrecording = "a"\n'
        'layout = "w"\nplanners = ["sclerp"]\n'
        '[layouts.w]\nkind = "brick"\nshape = "straight"\ncourses = 1\nbricks_per_course = 1\n'
        'start = { x = 0.45, y = 0.3, z = 0.0254, yaw_deg = 0.0 }\n'
        'pile = { pose = { x = 0.45, y = -0.1, z = 0.0254, yaw_deg = 0.0 }, '
        'rows = 1, cols = 1 }\n')
    (proj / "recordings" / "a").mkdir()
    r = invoke(proj, "run", "all", "--suite", "other")
    assert r.exit_code == 0, r.output
    return proj


def test_view_finds_units_of_any_suite_and_web_opens_no_browser(
        proj: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    p = _rrd_project(proj, monkeypatch)
    for args in (("view", "tiny"), ("view", "tiny", "--suite", "other")):
        r = invoke(p, *args, "--web", "--print-only")
        assert r.exit_code == 0, r.output
        cmd = r.output.split()
        assert "--serve-web" in cmd and "--web-viewer" not in cmd  # no browser
        assert str(p / "outputs/instances/tiny.rrd") in cmd
    cmd = invoke(p, "view", "tiny", "--web", "--open", "--print-only").output.split()
    assert "--web-viewer" in cmd
    r = invoke(p, "view", "tiny", "--suite", "default", "--print-only")
    assert r.exit_code == 2 and "unknown unit 'tiny' in suite 'default'" in r.output


def test_viewer_runs_with_rerun_analytics_off_without_touching_user_config(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from pipeline import view

    exe = shutil.which("rerun")
    if exe is None:
        pytest.skip("the rerun CLI is not installed")
    user_cfg = tmp_path / "user-config"
    monkeypatch.setenv("XDG_CONFIG_HOME", str(user_cfg))
    monkeypatch.delenv(view.ANALYTICS_ENV, raising=False)
    env = view.viewer_env(tmp_path)
    cfg = json.loads(subprocess.run([exe, "analytics", "config"], env=env, capture_output=True,
                                    text=True, timeout=60).stdout)
    assert cfg["analytics_enabled"] is False
    assert str(tmp_path / "outputs" / ".rerun-home") in cfg["config_file_path"]
    assert not (user_cfg / "rerun").exists()  # the user's config is untouched
    monkeypatch.setenv(view.ANALYTICS_ENV, "1")
    assert view.viewer_env(tmp_path)["XDG_CONFIG_HOME"] == str(user_cfg)  # opt back in


def _sigint_ignored_and_blocked() -> None:
    """In the command's process before exec: SIGINT ignored, as in a background job of a
    non-interactive shell, and blocked (both are inherited across exec; Python then installs
    no KeyboardInterrupt handler, and a blocked signal stays pending)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})


@pytest.mark.slow
@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc (Linux)")
@pytest.mark.parametrize("started", ["from_a_terminal", "with_sigint_ignored_and_blocked"])
def test_ctrl_c_stops_the_viewer(proj: Path, monkeypatch: pytest.MonkeyPatch,
                                 started: str) -> None:
    """Ctrl-C ends ``pipeline view --web`` and its viewer, however the command was started:
    the second case is what hung the command for good (it waited for a viewer no one
    stopped) before ``view.launch`` took SIGINT over."""
    if shutil.which("rerun") is None:
        pytest.skip("the rerun CLI is not installed")
    p = _rrd_project(proj, monkeypatch)
    env = dict(os.environ)
    cmd = [sys.executable, "-m", "pipeline", "--root", str(p), "view", "tiny", "--web"]
    drv = subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                           start_new_session=True,
                           preexec_fn=(_sigint_ignored_and_blocked if started != "from_a_terminal"
                                       else None))
    try:
        deadline = time.monotonic() + 60
        # wait for the viewer itself: the command's first child can be `rerun analytics
        # disable` (the viewer environment), which on a loaded machine lives over a second
        while not [d for d in _descendants(drv.pid) if b"--serve-web" in _cmdline(d)]:
            assert drv.poll() is None and time.monotonic() < deadline
            time.sleep(0.1)
        time.sleep(1.0)  # let the viewer start serving
        viewer = _descendants(drv.pid)
        drv.send_signal(signal.SIGINT)  # the command only, as a terminal's Ctrl-C would reach it
        # generous bounds: the test is about what happens, not how fast (the suite's other
        # worker may be running a whole suite beside it: 15 s was once too short)
        assert drv.wait(timeout=60) == 130
        deadline = time.monotonic() + 30
        while [v for v in viewer if _alive(v)] and time.monotonic() < deadline:
            time.sleep(0.05)
        assert not [v for v in viewer if _alive(v)], "the viewer outlived Ctrl-C"
    finally:
        with contextlib.suppress(ProcessLookupError, PermissionError):
            os.killpg(drv.pid, signal.SIGKILL)


def test_import_scan_sees_lazy_relative_and_parenthesised_imports(tmp_path: Path) -> None:
    f = tmp_path / "mod.py"
    f.write_text("def f():\n    from . import x, y as z\n    import p.q\n"
                 "from r import (s,\n    t)  # c\nfrom .. import u\n")
    assert cache._imports_of(str(f), 0, 0, "pkg.sub.mod", False) == (
        "pkg.sub", "pkg.sub.x", "pkg.sub.y", "p.q", "r", "r.s", "r.t", "pkg", "pkg.u")
