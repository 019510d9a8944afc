"""The layers, read from the code's imports (every ``import``, also inside functions).

``pipeline/`` is the ground floor: it imports no stage (stages bring their CLI commands and
viewer needs through the registry), its modules import no other module's private names, and
its import graph has no loop (e.g. runner <-> ray_executor both build on pipeline.executors).
"""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _imports(path: Path) -> list[tuple[str, list[str], int]]:
    """``(module, names imported from it, line)`` for every import statement in ``path``."""
    out = []
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            out += [(a.name, [], node.lineno) for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            out.append((node.module, [a.name for a in node.names], node.lineno))
    return out


def _pipeline_modules() -> dict[str, Path]:
    return {f"pipeline.{p.stem}": p for p in sorted((ROOT / "pipeline").glob("*.py"))}


def test_pipeline_imports_no_stage() -> None:
    bad = [f"{p.relative_to(ROOT)}:{line} imports {mod}"
           for p in _pipeline_modules().values()
           for mod, _, line in _imports(p) if mod == "stages" or mod.startswith("stages.")]
    assert bad == [], "pipeline/ must not import stages/:\n" + "\n".join(bad)


def test_pipeline_modules_import_no_private_names_of_each_other() -> None:
    bad = [f"{p.relative_to(ROOT)}:{line} takes {n} from {mod}"
           for p in _pipeline_modules().values()
           for mod, names, line in _imports(p) if mod.startswith("pipeline.")
           for n in names if n.startswith("_") and n != "__version__"]
    assert bad == [], "\n".join(bad)


def test_pipeline_import_graph_has_no_loop() -> None:
    mods = _pipeline_modules()
    graph = {m: set() for m in mods}
    for m, p in mods.items():
        for mod, names, _ in _imports(p):
            graph[m] |= {mod} & mods.keys()
            if mod == "pipeline":  # from pipeline import cache, config
                graph[m] |= {f"pipeline.{n}" for n in names} & mods.keys()
    assert graph["pipeline.runner"] and graph["pipeline.cli"], "the parse found no imports"
    state: dict[str, int] = {}

    def visit(m: str, path: list[str]) -> None:
        state[m] = 1
        for d in sorted(graph[m] - {m}):
            assert state.get(d) != 1, "import loop: " + " -> ".join([*path, m, d])
            if d not in state:
                visit(d, [*path, m])
        state[m] = 2

    for m in sorted(graph):
        if m not in state:
            visit(m, [])


def test_the_check_sees_a_stage_import(tmp_path: Path) -> None:
    """The parse catches a lazy import inside a function (the form the leaks had)."""
    f = tmp_path / "leak.py"
    f.write_text("def f():\n    from stages.common.scene import pose_msg\n    return pose_msg\n")
    assert _imports(f) == [("stages.common.scene", ["pose_msg"], 2)]
