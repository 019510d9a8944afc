"""The runner with the real ingest and segment stages: SIGKILL mid-run, `show`, `view`."""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from click.testing import CliRunner

from pipeline.cache import sha256_file
from pipeline.cli import cli

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture
def project(tmp_path: Path) -> Path:
    p = tmp_path / "proj"
    p.mkdir()
    shutil.copy(ROOT / "pipeline.toml", p / "pipeline.toml")
    shutil.copytree(ROOT / "recordings", p / "recordings",
                    ignore=shutil.ignore_patterns("*.py", "__pycache__"))
    return p


def _consistent(project: Path) -> int:
    """Every manifest's outputs exist with its hashes; returns the number of manifests."""
    n = 0
    for m in (project / "manifests").rglob("*.json"):
        data = json.loads(m.read_text())
        for rel, rec in data["outs"].items():
            assert sha256_file(project / rel) == rec["sha256"], rel
        n += 1
    return n


@pytest.mark.slow
def test_sigkill_real_ingest_and_segment_run(project: Path) -> None:
    cmd = [sys.executable, "-m", "pipeline.cli", "--root", str(project), "run", "segment"]
    seen = []
    for delay in (1.0, 2.0, 3.0):
        p = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                             env=dict(os.environ))
        time.sleep(delay)
        p.send_signal(signal.SIGKILL)
        p.wait()
        seen.append(_consistent(project))
    r = subprocess.run(cmd + ["--json"], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr[-2000:]
    assert _consistent(project) == 16  # 8 recordings x (ingest, segment)
    v = CliRunner().invoke(cli, ["--root", str(project), "verify"])
    assert v.exit_code == 0, v.output
    assert not list(project.rglob("*.tmp-*"))


def test_show_and_view_on_real_outputs(project: Path) -> None:
    r = CliRunner().invoke(cli, ["--root", str(project), "run", "ingest", "--json"])
    assert r.exit_code == 0, r.output
    mcap = project / "outputs" / "ingest" / "brick_demo_1.mcap"
    shown = CliRunner().invoke(cli, ["--root", str(project), "show", str(mcap)])
    assert shown.exit_code == 0
    assert "/demonstration" in shown.output and "metadata pipeline:" in shown.output
    info = json.loads(CliRunner().invoke(cli, ["--root", str(project), "show", str(mcap),
                                               "--json"]).stdout)
    assert info["metadata"]["pipeline"]["stage"] == "ingest"
    rrd = CliRunner().invoke(cli, ["--root", str(project), "show",
                                   str(mcap.with_suffix(".rrd")), "--json"])
    assert rrd.exit_code == 0 and json.loads(rrd.stdout)["entities"]
    view = CliRunner().invoke(cli, ["--root", str(project), "view", "brick_demo_1",
                                    "--print-only", "--timeline", "demo_time", "--at", "2.0"])
    assert view.exit_code == 0, view.output
    words = view.output.split()
    assert words[1].endswith("brick_demo_1.rrd") and words[-1].endswith(".rbl")
    assert Path(words[-1]).is_file()
    web = CliRunner().invoke(cli, ["--root", str(project), "view", "brick_demo_1",
                                   "--print-only", "--web"])
    assert "--bind 127.0.0.1" in web.output
    missing = CliRunner().invoke(cli, ["--root", str(project), "view", "nope", "--print-only"])
    assert missing.exit_code == 2 and "unknown unit 'nope'" in missing.output
