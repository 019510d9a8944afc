"""``pipeline verify``: re-hash every output against its manifest."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from pipeline import cache
from pipeline.executors import TMP_MARK


def verify(root: Path) -> tuple[list[dict[str, Any]], int]:
    """Problems (kind: missing / modified / corrupt) and the number of outputs checked."""
    problems: list[dict[str, Any]] = []
    checked = 0
    mdir = root / "manifests"
    for mpath in sorted(mdir.rglob("*.json")) if mdir.exists() else []:
        rel_m = mpath.relative_to(root).as_posix()
        if TMP_MARK in mpath.name:
            continue  # a temporary of a killed run (the next run removes it)
        try:
            m = json.loads(mpath.read_text())
        except ValueError as exc:
            problems.append({"kind": "corrupt", "path": rel_m, "detail": f"manifest: {exc}"})
            continue
        except OSError as exc:
            problems.append({"kind": "corrupt", "path": rel_m,
                             "detail": f"manifest unreadable: {exc.strerror}"})
            continue
        why = cache.manifest_problem(m)
        if why is not None:
            problems.append({"kind": "corrupt", "path": rel_m, "detail": f"manifest: {why}"})
            continue
        outs = {**m["outs"], **m["stats"].get("leaves", {})}
        for rel, rec in sorted(outs.items()):
            checked += 1
            p = root / rel
            if not p.exists():
                problems.append({"kind": "missing", "path": rel, "detail": f"(manifest {rel_m})"})
                continue
            sha = cache.sha256_file(p)
            if sha != rec["sha256"] or p.stat().st_size != rec["size"]:
                problems.append({"kind": "modified", "path": rel,
                                 "detail": f"sha256 {sha[:12]} != manifest {rec['sha256'][:12]}"})
                continue
            if rel.endswith(".mcap"):
                from pipeline.artifacts import McapReader
                from pipeline.errors import InputError

                try:
                    McapReader(p).summary()
                except InputError as exc:
                    problems.append({"kind": "corrupt", "path": rel, "detail": str(exc)})
    return problems, checked
