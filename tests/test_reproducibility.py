"""Results that survive another machine.

Two clones on one machine agree byte for byte (tests/test_e2e_smoke.py, the Ray test); another
machine does not: its CPU picks other SIMD kernels in numpy (AVX-512 or plain SSE instead of
AVX2), numba compiles for another target, BLAS splits work over other thread counts, so floats
differ in their last bits. What must not differ is the *result*. This test runs the smoke
suite as if on such a machine (numpy restricted to its baseline kernels, numba compiled for a
generic x86-64, one BLAS thread) with every layout coordinate moved by one ULP, and compares
with this machine's run by decoded value: the same Table I, the same placements, errors within
a tolerance. Byte identity is asserted nowhere here.

On the AVX2 machines of this kind the environment alone changes no bit of the outputs (numpy's
AVX2 and baseline float64 kernels agree; AVX-512 machines use other ones, which is where the
bundled recordings' last bits came from): the one-ULP nudge of the inputs is what moves every
number downstream, so the test asserts that it did.
"""

from __future__ import annotations

import math
import re
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from conftest import copy_project, run_suite_subprocess

SUITE = "smoke"
#: The environment of "another machine of this kind" (see the module docstring).
OTHER_MACHINE_ENV = {
    "NPY_DISABLE_CPU_FEATURES": "X86_V3 X86_V4",
    "NUMBA_CPU_NAME": "generic",
    "OPENBLAS_NUM_THREADS": "1",
    "OMP_NUM_THREADS": "1",
}
#: Placement errors of the two runs agree within these (decoded values, not bytes).
POS_ERR_TOL_M = 1.0e-3
YAW_ERR_TOL_DEG = 0.25


def nudge_layout_numbers(toml_text: str, layouts: tuple[str, ...]) -> str:
    """Move every decimal number of the named ``[layouts.*]`` tables up by one ULP.

    >>> nudge_layout_numbers('[layouts.a]\\nx = 0.05\\n[layouts.b]\\nx = 0.05\\n', ("a",))
    '[layouts.a]\\nx = 0.05000000000000001\\n[layouts.b]\\nx = 0.05\\n'
    """
    out, current = [], None
    for line in toml_text.splitlines(keepends=True):
        m = re.match(r"\[(?:\[)?([^\]]+)\]", line)
        if m:
            current = m.group(1)
        elif current in {f"layouts.{n}" for n in layouts}:
            line = re.sub(r"(?<![\w.])(-?\d+\.\d+)(?![\w.])",
                          lambda g: repr(float(np.nextafter(float(g.group(1)), math.inf))),
                          line)
        out.append(line)
    return "".join(out)


def _placements(project: Path) -> pd.DataFrame:
    df = pd.read_parquet(project / "outputs" / "report" / SUITE / "placements.parquet")
    return df.sort_values(["activity", "planner", "instance"]).reset_index(drop=True)


@pytest.mark.slow
def test_smoke_results_survive_another_machine_and_one_ulp(smoke_reference: Path,
                                                            tmp_path: Path) -> None:
    other = copy_project(tmp_path / "other")
    cfg = other / "pipeline.toml"
    text = cfg.read_text()
    nudged = nudge_layout_numbers(text, ("wall_smoke_short", "ceiling_smoke_1x1"))
    assert nudged != text
    cfg.write_text(nudged)
    run_suite_subprocess(other, SUITE, env=OTHER_MACHINE_ENV)

    # the inputs really moved: the instance goals differ in their bits
    a = (smoke_reference / "outputs/instances/smoke_wall-brick_demo_1.mcap").read_bytes()
    b = (other / "outputs/instances/smoke_wall-brick_demo_1.mcap").read_bytes()
    assert a != b

    rep_a = smoke_reference / "outputs" / "report" / SUITE
    rep_b = other / "outputs" / "report" / SUITE
    t1a, t1b = pd.read_csv(rep_a / "table1.csv"), pd.read_csv(rep_b / "table1.csv")
    pd.testing.assert_frame_equal(t1a, t1b)

    pa, pb = _placements(smoke_reference), _placements(other)
    keys = ["activity", "planner", "instance", "success"]
    pd.testing.assert_frame_equal(pa[keys], pb[keys])
    for col, tol in (("pos_err_m", POS_ERR_TOL_M), ("yaw_err_deg", YAW_ERR_TOL_DEG)):
        if col not in pa.columns:
            continue
        both = pa[col].notna() & pb[col].notna()
        assert (pa[col].notna() == pb[col].notna()).all(), col
        diff = (pa.loc[both, col] - pb.loc[both, col]).abs()
        assert (diff <= tol).all(), (col, diff.max())


def test_every_library_that_shapes_outputs_is_pinned_and_installed_at_its_pin() -> None:
    """constraints.txt (used by both README install commands) locks each library that is part
    of the cache key, and this environment runs exactly those builds."""
    from importlib import metadata

    from pipeline.cache import VERSIONED_LIBS

    root = Path(__file__).resolve().parents[1]
    pins = {}
    for line in (root / "constraints.txt").read_text().splitlines():
        line = line.split("#", 1)[0].strip()
        if line:
            name, _, version = line.partition("==")
            assert version, f"constraints.txt: {line!r} is not an exact pin"
            pins[name.strip().lower()] = version.strip()
    missing = [n for n in VERSIONED_LIBS if n.lower() not in pins]
    assert missing == [], f"not pinned in constraints.txt: {missing}"
    off = {n: (metadata.version(n), pins[n.lower()]) for n in VERSIONED_LIBS
           if metadata.version(n) != pins[n.lower()]}
    assert off == {}, f"installed != pinned (reinstall with README command 2): {off}"
    readme = (root / "README.md").read_text()
    assert readme.count("-c constraints.txt") >= 2
