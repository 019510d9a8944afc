"""DVC-style cache: content hashes, code hashes, manifests and staleness reasons.

A unit's cache key is the sha256 of canonical sorted JSON of: stage name, unit id, code hash,
parameter values, unit spec, input hashes and the versions of the libraries that shape the
output. ``manifests/<stage>/<unit>.json`` records the key with its parts and the outputs'
sha256 and size; it is written last, after every output has been renamed into place, so a
unit with a manifest is complete. Timings live under ``stats`` and are ignored by every
comparison. A corrupt manifest is logged, dropped and treated as a miss.
"""

from __future__ import annotations

import functools
import hashlib
import importlib.metadata
import importlib.util
import json
import logging
import os
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from pipeline.artifacts import dumps_canonical

log = logging.getLogger("pipeline.cache")

MANIFEST_VERSION = 1
#: Distributions whose versions shape outputs (part of every key).
VERSIONED_LIBS = (
    "numpy", "scipy", "pin", "example-robot-data", "pybullet", "mcap", "foxglove-sdk",
    "rerun-sdk", "toppra", "numba",
)
_CHUNK = 1 << 20


def sha256_file(path: Path) -> str:
    """Hex sha256 of a file's bytes."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        while chunk := f.read(_CHUNK):
            h.update(chunk)
    return h.hexdigest()


class HashCache:
    """Hashes files once per (size, mtime_ns, inode); seeded from manifests' recorded stats."""

    def __init__(self) -> None:
        self._known: dict[str, tuple[int, int, str]] = {}

    def remember(self, path: Path, size: int, mtime_ns: int, sha: str) -> None:
        self._known[str(path)] = (size, mtime_ns, sha)

    def sha(self, path: Path, trust_stat: bool = True) -> str:
        st = path.stat()
        known = self._known.get(str(path))
        if trust_stat and known and known[0] == st.st_size and known[1] == st.st_mtime_ns:
            return known[2]
        sha = sha256_file(path)
        self._known[str(path)] = (st.st_size, st.st_mtime_ns, sha)
        return sha


@functools.cache
def library_versions() -> dict[str, str]:
    """Installed versions of :data:`VERSIONED_LIBS` (without importing them)."""
    out = {}
    for name in VERSIONED_LIBS:
        try:
            out[name] = importlib.metadata.version(name)
        except importlib.metadata.PackageNotFoundError:
            out[name] = "absent"
    return out


def _module_files(name: str) -> list[tuple[str, Path]]:
    """``(stable key, path)`` of each source file of a package or module.

    Keys are ``<module>/<path inside the package>`` (``stages.plan/io.py``), so they do not
    depend on where the code is installed and never collide.
    """
    spec = importlib.util.find_spec(name)
    if spec is None or spec.origin is None and not spec.submodule_search_locations:
        raise ModuleNotFoundError(f"code module {name!r} not found")
    if spec.submodule_search_locations:
        files: list[tuple[str, Path]] = []
        for loc in spec.submodule_search_locations:
            for p in sorted(Path(loc).rglob("*.py")):
                if "__pycache__" not in p.parts:
                    files.append((f"{name}/{p.relative_to(loc).as_posix()}", p))
        return files
    return [(f"{name}/{Path(spec.origin).name}", Path(spec.origin))]  # type: ignore[arg-type]


def code_hashes(modules: Iterable[str], root: Path | None = None) -> dict[str, str]:
    """sha256 of each source file of the given packages/modules, keyed by a stable name."""
    out: dict[str, str] = {}
    for m in modules:
        for key, f in _module_files(m):
            out[key] = sha256_file(f)
    return dict(sorted(out.items()))


def code_hash(files: Mapping[str, str]) -> str:
    """One hash over the per-file hashes."""
    return hashlib.sha256(dumps_canonical(files)).hexdigest()


@dataclass(frozen=True)
class KeyParts:
    """Everything that enters a unit's cache key."""

    stage: str
    unit_id: str
    code: Mapping[str, str]
    params: Mapping[str, Any]
    spec: Mapping[str, Any]
    deps: Mapping[str, str]
    versions: Mapping[str, str]

    def key(self) -> str:
        return hashlib.sha256(dumps_canonical({
            "stage": self.stage, "unit": self.unit_id, "code": code_hash(self.code),
            "params": self.params, "spec": self.spec, "deps": self.deps,
            "versions": self.versions,
        })).hexdigest()


def manifest_path(root: Path, stage: str, unit_id: str) -> Path:
    return root / "manifests" / stage / f"{unit_id}.json"


def read_manifest(path: Path) -> dict[str, Any] | None:
    """The manifest, or None when missing; a corrupt one is logged, removed and a miss."""
    try:
        text = path.read_text()
    except FileNotFoundError:
        return None
    try:
        m = json.loads(text)
        if not isinstance(m, dict) or m.get("version") != MANIFEST_VERSION or "key" not in m:
            raise ValueError("not a manifest of this version")
        for k in ("outs", "deps", "params", "code"):
            if not isinstance(m.get(k), dict):
                raise ValueError(f"field {k!r} missing")
        return m
    except (ValueError, TypeError) as exc:
        log.warning("corrupt manifest %s dropped (%s)", path, exc)
        try:
            path.unlink()
        except OSError:
            pass
        return None


#: Output suffixes that are leaves: never inputs, bytes not deterministic (Rerun files and
#: wall-clock timing measurements).
LEAF_SUFFIXES = (".rrd", ".timing.json")


def is_leaf(rel: str) -> bool:
    return rel.endswith(LEAF_SUFFIXES)


def build_manifest(parts: KeyParts, outs: Mapping[str, tuple[str, int]],
                   summary: Mapping[str, Any], duration_s: float) -> dict[str, Any]:
    """The manifest dict; everything but ``stats`` is identical for identical runs.

    Deterministic outputs go to ``outs``; leaves (``.rrd``, whose bytes hold time-based ids)
    are recorded under ``stats.leaves`` with the timings, so ``verify`` still re-hashes them.
    """
    leaves = {p: {"sha256": h, "size": s} for p, (h, s) in sorted(outs.items()) if is_leaf(p)}
    return {
        "version": MANIFEST_VERSION,
        "stage": parts.stage,
        "unit": parts.unit_id,
        "key": parts.key(),
        "code_hash": code_hash(parts.code),
        "code": dict(parts.code),
        "params": dict(parts.params),
        "spec": dict(parts.spec),
        "deps": {p: {"sha256": h} for p, h in sorted(parts.deps.items())},
        "outs": {p: {"sha256": h, "size": s} for p, (h, s) in sorted(outs.items())
                 if not is_leaf(p)},
        "versions": dict(parts.versions),
        "summary": dict(summary),
        "stats": {"duration_s": round(duration_s, 3), "leaves": leaves},
    }


def write_json_atomic(path: Path, obj: Any) -> None:
    """Write JSON to a temporary file in the same folder, fsync, rename into place."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + f".tmp-{os.getpid()}")
    data = json.dumps(obj, sort_keys=True, indent=1, allow_nan=False) + "\n"
    with open(tmp, "w") as f:
        f.write(data)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


def explain(manifest: Mapping[str, Any] | None, parts: KeyParts | None, root: Path,
            outs: Iterable[str], hashes: HashCache, deep: bool = False) -> list[str]:
    """Why a unit is stale (empty list = up to date). Cheapest checks first.

    ``parts`` is None when an input is missing (then the unit cannot be evaluated yet).
    With ``deep`` every output is re-hashed (``pipeline verify``); otherwise a matching
    size and mtime is trusted.
    """
    if manifest is None:
        return ["no manifest (never run, interrupted, or dropped as corrupt)"]
    reasons: list[str] = []
    mouts = {**manifest["outs"], **manifest.get("stats", {}).get("leaves", {})}
    for rel in outs:
        p = root / rel
        if not p.exists():
            reasons.append(f"output {rel} missing")
        elif rel not in mouts:
            reasons.append(f"output {rel} not in manifest")
    if reasons:
        return reasons
    if parts is None:
        return ["an input is missing"]
    if manifest["code"] != dict(parts.code):
        changed = sorted(set(manifest["code"].items()) ^ set(parts.code.items()))
        names = sorted({k for k, _ in changed})
        reasons.append(f"code changed: {', '.join(names[:5])}")
    if manifest["params"] != _jsonround(parts.params):
        for k in sorted(set(manifest["params"]) | set(parts.params)):
            old = manifest["params"].get(k, "<absent>")
            new = _jsonround(parts.params).get(k, "<absent>")
            if old != new:
                reasons.append(f"parameter {parts.stage}.{k} changed: {old!r} -> {new!r}")
    if manifest.get("spec", {}) != _jsonround(parts.spec):
        reasons.append("unit definition changed (activity / recording spec)")
    if manifest.get("versions") != dict(parts.versions):
        reasons.append("library versions changed")
    mdeps = {p: d["sha256"] for p, d in manifest["deps"].items()}
    for rel in sorted(set(mdeps) | set(parts.deps)):
        if mdeps.get(rel) != parts.deps.get(rel):
            reasons.append(f"input {rel} changed")
    if reasons:
        return reasons
    for rel in outs:
        p = root / rel
        rec = mouts[rel]
        st = p.stat()
        if st.st_size != rec["size"]:
            reasons.append(f"output {rel} modified (size {rec['size']} -> {st.st_size})")
            continue
        if hashes.sha(p, trust_stat=not deep) != rec["sha256"]:
            reasons.append(f"output {rel} modified (content hash differs)")
    return reasons


def _jsonround(obj: Mapping[str, Any]) -> Any:
    return json.loads(dumps_canonical(obj))
