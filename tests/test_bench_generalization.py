"""The random-layout generator of bench/bench_generalization.py, and generated layouts end to end
through instances (geometry, automatic piles, feasibility) and the plan stage's planner.

The planner part uses a small synthetic demonstration (lift off the pile, come down onto the
goal) so it runs in seconds; the bench itself runs the bundled recordings through simulate.
"""

from __future__ import annotations

import importlib.util
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def gen():
    spec = importlib.util.spec_from_file_location("bench_generalization",
                                                  ROOT / "bench" / "bench_generalization.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


#: The one seed the tests draw from (its first polyline has a pile and feasible instances).
SEED = 1


@pytest.fixture(scope="module")
def drawn(gen):
    """``gen.generate(3, SEED)``: a polyline, an arc and a ceiling, and the refusals."""
    return gen.generate(3, SEED)


@pytest.mark.slow(seconds=40)
def test_generator_is_seeded_and_draws_layouts_the_stage_accepts(gen, drawn):
    """Slimmed in session 6: it drew seeds 0 and 1 (each twice), and the end-to-end test
    drew seed 1's first polyline a third time; the draws are the cost (each wall's base
    search builds the layout several times). Now one seed is drawn once for both tests and
    once more here for the same-seed check: the checks per drawn layout are unchanged (one
    polyline, one arc and one ceiling, each re-checked by the instances core), one seed's
    sample fewer. CPU seconds (user + sys of the pytest process and its children per test
    phase, ``pytest -n 0`` of this file, on the 2-core machine loaded by a benchmark; the end
    to end test compiled the plan kernels both times): before 169 (seed 0: 36.5, seed 1:
    37.5, end to end 95.1), after 112 (the draw 14.4, this test 26.2, end to end 71.3)."""
    a, refused_a = drawn
    b, _ = gen.generate(3, SEED)
    assert a == b  # same seed, same layouts
    assert [x["layout"]["shape"] for x in a] == ["polyline", "arc", "ceiling"]
    for act in a:
        assert act["layout"]["coordinates"] == "base"
        assert gen.geometry_ok(act) == ""
        if act["layout"]["shape"] == "polyline":
            assert 2 <= len(act["layout"]["vertices_m"]) - 1 <= 5
            assert all(round(v, 3) == v for p in act["layout"]["vertices_m"] for v in p)
        if act["layout"]["shape"] == "arc":
            assert 0.35 <= act["layout"]["radius_m"] <= 0.8
            assert abs(act["layout"]["span_deg"]) <= 300
        if act["layout"]["shape"] == "ceiling":
            assert 1 <= act["layout"]["n"] <= 4 and 1 <= act["layout"]["m"] <= 4
    assert all(isinstance(r, str) and r for r in refused_a)


@pytest.mark.slow(seconds=30)
def test_a_generated_wall_end_to_end_the_verdict_and_the_planner_agree(gen, drawn):
    """The seed's first polyline (random base pose, automatic pile): every instance declared
    feasible is planned by sclerp_sew, the rest are not attempted."""
    from conftest import lift_carry_lower

    from stages.common import grasp
    from stages.common.robot import load_panda
    from stages.instances.feasibility import FeasibilityOptions, assess_instances
    from stages.instances.params import Params
    from stages.instances.stage import build_from_tables
    from stages.plan.inputs import build_tasks, scene_for
    from stages.plan.params import Params as PlanParams
    from stages.plan.planner import plan_activity

    act = drawn[0][0]
    assert act["layout"]["shape"] == "polyline"
    acts = build_from_tables("g", "g", act["layout"], act["base"], Params(feasibility=False))
    assert acts.site and acts.site[0]["what"] == "pile"
    seg = lift_carry_lower()
    panda = load_panda()
    out = assess_instances(panda, acts, seg, PlanParams(), FeasibilityOptions(), 0.0, 0.01,
                           1e-6)
    assert len(out.verdicts) == len(acts.instances)
    skip = {i: (v.leg, v.reason) for i, v in out.infeasible().items()}
    size = acts.instances[0].object_size_m
    T_obj_tcp = grasp.T_obj_tcp("brick", size)
    # the plan stage's own scene: the analysis checks collisions (and applies the set-down
    # repair) as the planner does, so the planner must be given the same scene to agree
    plan = plan_activity(panda, "g", "sclerp_sew", "brick", size, T_obj_tcp,
                         build_tasks(seg, out), PlanParams(failure_policy="skip"),
                         scene=scene_for(out, T_obj_tcp, size), infeasible=skip)
    for p, v in zip(plan.instances, out.verdicts, strict=True):
        assert p.status == ("success" if v.feasible else "infeasible"), (p.index, p.failure)
