"""Parameters of the report stage (``[stages.report]``)."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Params:
    """Report settings.

    Attributes:
        pos_tol_m: brick position threshold drawn on the error plot (the paper: 0.0075 m).
        yaw_tol_deg: brick yaw threshold drawn on the error plot (the paper: 2 degrees).
        title: title of the HTML page.
        differences: statements of what differs from the paper's setup, shown next to the
            comparison in every report format.
    """

    pos_tol_m: float = 0.0075
    yaw_tol_deg: float = 2.0
    title: str = "Construction from one demonstration: results"
    differences: tuple[str, ...] = (
        "Demonstrations are synthetic (recordings/virtual_demonstrator.py), not recorded in VR.",
        "Robot base placement, pile / tile-stack positions and ceiling frame positions are ours "
        "(pipeline.toml [layouts.*]); the paper does not give them.",
        "Layout sizes are ours: walls have room for more bricks than the planners manage, so "
        "the count measures the planner (the paper's walls had 12 bricks in its text but up to "
        "21 in its Table I).",
        "Table I shows two counts per wall cell: bricks placed until the first failure of any "
        "kind (planner, collision check or simulation) and, as the paper counts, until the "
        "planner first fails; our planner also checks collisions, which the paper's did not.",
        "The tile tool is ours (the paper does not say how its tile is held): a vacuum pad on a "
        "0.15 m rod leaning 15 degrees, near the edge that goes up last; the demonstrations tilt "
        "the tile about 40 degrees (docs/DECISIONS.md, 'Ceiling tiles'). A tile activity "
        "succeeds when every tile is inserted without a frame collision and stays supported.",
    )
