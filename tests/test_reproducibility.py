"""Results that survive another machine.

Two clones on one machine agree byte for byte (tests/test_e2e_smoke.py, the Ray test); another
machine does not: its CPU picks other SIMD kernels in numpy (AVX-512 or plain SSE instead of
AVX2), its BLAS picks another kernel for its core and splits work over other thread counts, so
floats differ in their last bits. What must not differ is the *result*. This test runs the
smoke suite as if on such a machine (numpy restricted to its baseline kernels, OpenBLAS told
it runs on a Sandy Bridge core: AVX without FMA, another dgemm kernel than this machine's, one
BLAS thread) with every layout coordinate moved by one ULP, and compares with this machine's
run by decoded value: the same Table I, the same placements, errors within a tolerance. Byte
identity is asserted nowhere here.

On the AVX2 machines of this kind the numpy and numba environment alone changed no bit of
the outputs (numpy's AVX2 and baseline float64 kernels agree; AVX-512 machines use other ones,
which is where the bundled recordings' last bits came from). The BLAS core does change last
bits: ``a @ a`` of a random 64 x 64 matrix differs by one ULP between OpenBLAS's SkylakeX
kernel (what it picks on the AVX-512 Xeon it was measured on; an AVX2 EPYC picks Haswell) and
``OPENBLAS_CORETYPE=Sandybridge``. The one-ULP
nudge of the inputs moves every number downstream, so the test asserts that it did.

What it proves, and what it no longer pays for: issue 14 item 4 asks for "a test that perturbs
inputs by 1 ULP (or runs with a different thread count / BLAS kernel)" and the same Table I
for the smoke suite; this run has all three. It used to compile every numba kernel for a
generic x86-64 as well (``NUMBA_CPU_NAME=generic``): about 120 s of CPU (a cache entry no
other test uses) for a difference that changed no bit (numba contracts to FMA and reassociates
only under fastmath, which the kernels do not use). The run now loads the kernels the smoke
reference compiled, and the other BLAS kernel is the "other machine"'s compiled-code
difference; the other project holds the suite's two recordings only (``copy_project``).
Cost: 307 s wall in session 5's --durations of the suite (loaded machine), of which about
120 s of CPU was the generic compile (a cold compile of both kernel sets, the same work as a
fresh clone's first run); what is left is one smoke run with the kernels loaded from the
cache. How to measure it: CPU seconds (user + sys, children included) of ``pytest -n 0
--timeout 0`` of this test; wall times on a loaded machine are not speed figures.
"""

from __future__ import annotations

import math
import re
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from conftest import copy_project, run_suite_subprocess, suite_recordings

SUITE = "smoke"
#: The environment of "another machine of this kind" (see the module docstring).
OTHER_MACHINE_ENV = {
    "NPY_DISABLE_CPU_FEATURES": "X86_V3 X86_V4",
    "OPENBLAS_CORETYPE": "Sandybridge",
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


@pytest.mark.slow(seconds=190)
def test_smoke_results_survive_another_machine_and_one_ulp(smoke_reference: Path,
                                                            tmp_path: Path) -> None:
    other = copy_project(tmp_path / "other", suite_recordings(SUITE))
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
