"""The paper's Table I (simulation, fixed base), transcribed for side-by-side comparison.

Walls: bricks placed before the planner first hit a joint limit, per demonstration and
layout, ours (ScLERP + SEW) vs the baseline (ScLERP alone). Ceiling: success (True) or
failure (False) per demonstration and frame position. Totals: 303 vs 260 bricks,
15/16 vs 0/16 tiles.
"""

from __future__ import annotations

ROWS = ("Demo 1", "Demo 2", "Demo 3", "Demo 4")
WALL_COLUMNS = ("Layout 1", "Layout 2", "Layout 3", "Layout 4", "Layout 5")
CEILING_COLUMNS = ("Position 1", "Position 2", "Position 3", "Position 4")
#: Planner names of this project that the paper's "Ours" / "Baseline" columns correspond to.
OURS, BASELINE = "sclerp_sew", "sclerp"

#: (ours, baseline) bricks placed, rows Demo 1-4, columns Layout 1-5.
WALL: dict[str, tuple[tuple[int, int], ...]] = {
    "Demo 1": ((15, 0), (15, 15), (9, 9), (12, 12), (18, 15)),
    "Demo 2": ((15, 15), (15, 12), (15, 15), (12, 12), (21, 18)),
    "Demo 3": ((15, 12), (12, 12), (15, 9), (12, 11), (18, 18)),
    "Demo 4": ((15, 15), (15, 12), (21, 18), (12, 12), (21, 18)),
}
#: (ours, baseline) success, rows Demo 1-4, columns Position 1-4.
CEILING: dict[str, tuple[tuple[bool, bool], ...]] = {
    "Demo 1": ((True, False),) * 4,
    "Demo 2": ((True, False),) * 4,
    "Demo 3": ((True, False), (False, False), (True, False), (True, False)),
    "Demo 4": ((True, False),) * 4,
}


def paper_cell(row: str, column: str, planner: str) -> int | bool | None:
    """The paper's figure for one cell and planner (None when the paper has no such cell)."""
    if planner not in (OURS, BASELINE):
        return None
    k = 0 if planner == OURS else 1
    if row in WALL and column in WALL_COLUMNS:
        return WALL[row][WALL_COLUMNS.index(column)][k]
    if row in CEILING and column in CEILING_COLUMNS:
        return CEILING[row][CEILING_COLUMNS.index(column)][k]
    return None


def totals() -> dict[str, int]:
    """The paper's totals: bricks ours/baseline, tiles ours/baseline (out of 16)."""
    return {
        "bricks_ours": sum(c[0] for r in WALL.values() for c in r),
        "bricks_baseline": sum(c[1] for r in WALL.values() for c in r),
        "tiles_ours": sum(c[0] for r in CEILING.values() for c in r),
        "tiles_baseline": sum(c[1] for r in CEILING.values() for c in r),
    }
