"""Where the report finds each activity/planner's artifacts (light: no pandas)."""

from __future__ import annotations


def unit_paths(activity: str, planner: str) -> dict[str, str]:
    """Project-relative paths of one activity/planner's artifacts."""
    return {
        "instances": f"outputs/instances/{activity}.mcap",
        "plan": f"outputs/plan/{activity}/{planner}.mcap",
        "plan_timing": f"outputs/plan/{activity}/{planner}.timing.json",
        "simulate": f"outputs/simulate/{activity}/{planner}.mcap",
    }
