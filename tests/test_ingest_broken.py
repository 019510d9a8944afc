"""Every recording in tests/data/broken/ must fail with its documented one-line error and
write nothing."""

from __future__ import annotations

import tomllib
from pathlib import Path

import pytest

from pipeline.errors import InputError
from stages.ingest.stage import check_recording

BROKEN = Path(__file__).parent / "data" / "broken"
CASES = sorted(d.name for d in BROKEN.iterdir() if (d / "expect.toml").is_file())


def test_corpus_has_at_least_20_cases() -> None:
    assert len(CASES) >= 20


@pytest.mark.parametrize("name", CASES)
def test_broken_recording_gives_its_error(name: str, tmp_path: Path) -> None:
    folder = BROKEN / name
    expect = tomllib.loads((folder / "expect.toml").read_text())
    out = tmp_path / "out.mcap"
    with pytest.raises(InputError) as info:
        check_recording(folder, out)
    err = info.value
    msg = str(err)
    assert "\n" not in msg, msg
    assert Path(err.file).name == expect["file"], msg
    assert (err.where or "") == expect["where"], msg
    assert expect["problem"] in err.problem, msg
    assert not out.exists() and not list(tmp_path.iterdir())
