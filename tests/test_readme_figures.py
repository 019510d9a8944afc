"""The README's "where it stands" table is what the default run reports (not typed figures)."""

from __future__ import annotations

from pathlib import Path

import pandas as pd
import pytest
from conftest import copy_project, run_suite_subprocess, suite_recordings

from stages.report import readme

ROOT = Path(__file__).resolve().parents[1]


def test_block_round_trip() -> None:
    text = "a\n" + readme.BEGIN.format(suite="x") + "\nold\n" + readme.END.format(suite="x") + "\nb"
    new = readme.replace_block(text, "x", "new table")
    assert readme.extract_block(new, "x") == "new table"
    assert new.startswith("a\n") and new.endswith("\nb")
    assert readme.extract_block("no markers", "x") is None


@pytest.mark.slow(seconds=250)
def test_readme_default_figures_are_what_the_default_run_gives(tmp_path: Path,
                                                               compiled_kernels: None) -> None:
    block = readme.extract_block((ROOT / "README.md").read_text(), "default")
    assert block is not None, "README.md has no generated default-suite block"
    proj = copy_project(tmp_path / "project", suite_recordings("default"))
    run_suite_subprocess(proj, "default", "-j", "2")
    summary = pd.read_csv(proj / "outputs" / "report" / "default" / "summary.csv")
    table = readme.results_table(summary)
    assert block.startswith(table), (
        "README's default-suite figures differ from the run: regenerate them with "
        "`python bench/readme_figures.py --suite default --write`\n" + table)
