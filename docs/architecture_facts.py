"""The values docs/ARCHITECTURE.md quotes, read from the code (never typed by hand).

Each fact stands in the page between ``<!-- fact:NAME -->`` and ``<!-- /fact -->``;
``python docs/architecture_facts.py`` rewrites them from the code, and
tests/test_architecture_doc.py fails when the page and the code disagree.
"""

from __future__ import annotations

import re
import sys
from pathlib import Path

DOC = Path(__file__).resolve().parent / "ARCHITECTURE.md"
_FACT = re.compile(r"<!-- fact:(\w+) -->(.*?)<!-- /fact -->", re.S)


def _g(v: float) -> str:
    return f"{v:.4g}" if abs(v) < 1 else f"{v:g}"


def facts() -> dict[str, str]:
    """``{name: text}`` of every fact the page quotes."""
    from stages.common import grasp, scene
    from stages.common.ceiling import CeilingFrameSpec
    from stages.instances.params import Params as InstancesParams

    ip = InstancesParams()
    c = CeilingFrameSpec()
    size = ", ".join
    return {
        "brick_size_m": f"({size(_g(v) for v in ip.brick_size_m)})",
        "tile_size_m": f"({size(_g(v) for v in ip.tile_size_m)})",
        "pitch_m": f"{c.pitch_m:.3f}",
        "face_width_m": f"{c.face_width_m:.3f}",
        "opening_m": f"{c.opening_m:.3f}",
        "web_clear_m": f"{c.web_clear_m:.3f}",
        "flange_thickness_m": f"{c.flange_thickness_m:.3f}",
        "web_height_m": f"{c.web_height_m:.3f}",
        "web_thickness_m": f"{c.web_thickness_m:.3f}",
        "brick_breadth_m": f"{ip.brick_size_m[1]:.4f}",
        "brick_grasp_height_mm": f"{1e3 * grasp.BRICK_GRASP_HEIGHT_M:g}",
        "tile_pad_extension_m": f"{grasp.TILE_PAD_EXTENSION_M:g}",
        "ground_z_m": f"{scene.GROUND_Z_M:g}",
        "finger_open_m": f"{scene.FINGER_OPEN_M:g}",
    }


def render(text: str) -> str:
    """``text`` with every fact replaced by its value from the code.

    Raises:
        KeyError: the page names a fact :func:`facts` does not know.
    """
    values = facts()
    return _FACT.sub(lambda m: f"<!-- fact:{m.group(1)} -->{values[m.group(1)]}<!-- /fact -->",
                     text)


def named(text: str) -> list[str]:
    """The facts the page quotes, in order."""
    return [m.group(1) for m in _FACT.finditer(text)]


if __name__ == "__main__":
    sys.path.insert(0, str(DOC.parents[1]))
    DOC.write_text(render(DOC.read_text()))
    print(f"{DOC}: {len(named(DOC.read_text()))} facts from the code")
