"""DVC-style cache: content hashes, code hashes, manifests and staleness reasons.

A unit's cache key is the sha256 of canonical sorted JSON of: stage name, unit id, code hash,
parameter values, unit spec, input hashes and the versions of the libraries that shape the
output. ``manifests/<stage>/<unit>.json`` records the key with its parts and the outputs'
sha256 and size; it is written last, after every output has been renamed into place, so a
unit with a manifest is complete. Provenance (code file hashes, library versions) lives
only here, never inside the artifacts, so an artifact's bytes change only when its content
does and downstream units, keyed on their inputs' content hashes, stop at an unchanged output.
Timings live under ``stats`` and are ignored by every comparison. A manifest that is not valid
against its schema (:func:`manifest_problem`) is logged and treated as a miss.
"""

from __future__ import annotations

import contextlib
import functools
import hashlib
import importlib.metadata
import importlib.util
import json
import logging
import os
import re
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
    "rerun-sdk", "toppra", "numba", "llvmlite", "coal", "pandas", "pyarrow", "matplotlib",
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


#: Top-level packages of the project: imports into them are followed (and hashed); imports of
#: anything else (numpy, pinocchio, ...) are covered by :data:`VERSIONED_LIBS` instead.
PROJECT_PACKAGES = ("pipeline", "stages")
#: Orchestration modules: they decide what runs and record it, never what bytes a stage
#: writes, so their imports are not followed (a stage importing one, e.g. the report's audit
#: helper, is not made stale by every runner edit). Missing a module here only costs reruns.
ORCHESTRATION = ("pipeline.runner", "pipeline.ray_executor", "pipeline.cli", "pipeline.view",
                 "pipeline.show", "pipeline.verify", "pipeline.registry", "pipeline.cache",
                 "pipeline.logs", "pipeline.__main__")


def _locations(top: str) -> list[Path]:
    """Where a top-level package (its folders) or module (its file) lives; [] if unknown."""
    try:
        spec = importlib.util.find_spec(top)
    except (ImportError, ValueError):
        return []
    if spec is None:
        return []
    if spec.submodule_search_locations:
        return [Path(p) for p in spec.submodule_search_locations]
    return [Path(spec.origin)] if spec.origin and spec.origin.endswith(".py") else []


def _resolve(module: str) -> tuple[str, Path, bool] | None:
    """``(stable key, file, is_package)`` of a project module, or None if it is not a file.

    The key is the file's path inside its top-level package's parent (``stages/plan/io.py``),
    so it does not depend on where the code is installed. A namespace package (a folder
    without ``__init__.py``) resolves to its folder, with nothing to hash.
    """
    top, *rest = module.split(".")
    for loc in _locations(top):
        if loc.is_file():
            if not rest:
                return loc.name, loc, False
            continue
        base = loc.joinpath(*rest)
        init = base / "__init__.py"
        if init.is_file():
            return f"{top}/{init.relative_to(loc).as_posix()}", init, True
        if rest and base.with_suffix(".py").is_file():
            f = base.with_suffix(".py")
            return f"{top}/{f.relative_to(loc).as_posix()}", f, False
        if base.is_dir():
            return f"{top}/{base.relative_to(loc).as_posix()}/", base, True
    return None


#: An import statement anywhere (function bodies included): ``from X import a, (b, c)`` or
#: ``import X, Y as Z``. A regex, not ``ast.walk`` (10x faster on the whole project); a false
#: hit (a docstring line shaped like an import) can only add a file to a code hash.
_IMPORT_RE = re.compile(
    r"^[ \t]*(?:from[ \t]+(\.*[\w.]*)[ \t]+import[ \t]+(\([^)]*\)|[^\n#;]*)"
    r"|import[ \t]+([^\n#;]+))", re.M)


@functools.lru_cache(maxsize=4096)
def _imports_of(path: str, mtime_ns: int, size: int, module: str, is_pkg: bool
                ) -> tuple[str, ...]:
    """Absolute names of every module a source file imports (anywhere in it, lazy imports in
    function bodies included; ``from a import b`` yields ``a`` and ``a.b``; relative imports
    are resolved against ``module``).
    """
    del mtime_ns, size  # cache key only
    try:
        text = Path(path).read_text(encoding="utf-8", errors="replace")
    except OSError:
        return ()
    package = module if is_pkg else module.rpartition(".")[0]
    names: list[str] = []
    for m in _IMPORT_RE.finditer(text):
        src, what, plain = m.groups()
        if plain is not None:
            names.extend(n.split(" as ")[0].strip() for n in plain.split(","))
            continue
        level = len(src) - len(src.lstrip("."))
        mod = src[level:]
        if level:
            parts = package.split(".") if package else []
            parts = parts[: len(parts) - (level - 1)]
            base = ".".join([*parts, *([mod] if mod else [])])
        else:
            base = mod
        if base:
            names.append(base)
        for n in what.strip().strip("()").replace("\\", " ").split(","):
            n = n.split(" as ")[0].strip()
            if n and n != "*" and n.isidentifier():
                names.append(f"{base}.{n}" if base else n)
    return tuple(dict.fromkeys(n for n in names if n))


def import_closure(roots: Iterable[str], packages: Iterable[str] = PROJECT_PACKAGES
                   ) -> dict[str, Path]:
    """Every project source file the ``roots`` run: the transitive closure of their imports.

    A root that is a package contributes all of its files (``Stage.code`` entries); a root
    module, its own file. Then every ``import`` / ``from ... import`` found in any of those
    files (function bodies included: stage shells import lazily) is followed when its
    top-level package is one of ``packages`` or a root's; the ``__init__.py`` of each
    enclosing package counts too (importing ``a.b.c`` runs ``a`` and ``a.b``).

    Args:
        roots: module or package names, e.g. ``("stages.plan.stage",)``.
        packages: top-level packages whose imports are followed.

    Returns:
        ``{stable key: file}`` sorted by key (keys as in :func:`_resolve`).

    Raises:
        ModuleNotFoundError: a root cannot be found.

    Example:
        >>> sorted(import_closure(["pipeline.errors"]))
        ['pipeline/__init__.py', 'pipeline/errors.py']
    """
    roots = list(roots)
    follow = set(packages) | {r.split(".")[0] for r in roots}
    files: dict[str, Path] = {}
    seen: set[str] = set()
    stack: list[str] = []
    for r in roots:
        hit = _resolve(r)
        if hit is None:
            raise ModuleNotFoundError(f"code module {r!r} not found")
        stack.append(r)
        _key, path, is_pkg = hit
        if is_pkg:  # a whole package: every module in it is a root
            folder = path if path.is_dir() else path.parent
            for f in sorted(folder.rglob("*.py")):
                if "__pycache__" in f.parts:
                    continue
                rel = f.relative_to(folder).with_suffix("").parts
                rel = rel[:-1] if rel[-1] == "__init__" else rel
                stack.append(".".join([r, *rel]))
    while stack:
        mod = stack.pop()
        if mod in seen:
            continue
        seen.add(mod)
        parts = mod.split(".")
        if parts[0] not in follow or mod in ORCHESTRATION:
            continue
        stack.extend(".".join(parts[:i]) for i in range(1, len(parts)))  # enclosing packages
        hit = _resolve(mod)
        if hit is None:
            continue  # a name imported from a module, not a module
        key, path, is_pkg = hit
        if not path.is_file():
            continue  # a namespace package: nothing runs
        files[key] = path
        st = path.stat()
        stack.extend(_imports_of(str(path), st.st_mtime_ns, st.st_size, mod, is_pkg))
    return dict(sorted(files.items()))


def code_hashes(modules: Iterable[str]) -> dict[str, str]:
    """sha256 of each project source file ``modules`` run (:func:`import_closure`)."""
    return {k: sha256_file(f) for k, f in import_closure(modules).items()}


def stage_code_hashes(stage: Any) -> dict[str, str]:
    """A stage's code: the import closure of its shell's module plus its ``code`` extras."""
    return code_hashes((type(stage).__module__, *getattr(stage, "code", ())))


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


_HEX64 = frozenset("0123456789abcdef")


def _is_sha(v: Any) -> bool:
    return isinstance(v, str) and len(v) == 64 and set(v) <= _HEX64


def _file_records(m: Mapping[str, Any], field: str, sized: bool) -> str | None:
    recs = m[field]
    if not isinstance(recs, dict):
        return f"{field!r} is {type(recs).__name__}, not an object"
    for rel, rec in recs.items():
        if not isinstance(rec, dict) or not _is_sha(rec.get("sha256")):
            return f"{field}[{rel!r}] has no sha256 of 64 hex digits"
        if sized and (not isinstance(rec.get("size"), int) or isinstance(rec["size"], bool)
                      or rec["size"] < 0):
            return f"{field}[{rel!r}] has no size (a non-negative integer)"
    return None


#: The manifest's fields and their JSON types (every one required).
MANIFEST_FIELDS: dict[str, type | tuple[type, ...]] = {
    "version": int, "stage": str, "unit": str, "key": str, "code_hash": str, "code": dict,
    "params": dict, "spec": dict, "deps": dict, "outs": dict, "versions": dict,
    "summary": dict, "stats": dict,
}


def manifest_problem(m: Any, stage: str | None = None, unit_id: str | None = None
                     ) -> str | None:
    """What is wrong with a parsed manifest against its schema (None: valid).

    Checks every field's presence and type, hex sha256 and integer sizes of every output and
    leaf, hex sha256 of every input and code file, and (when given) the stage and unit.

    Example:
        >>> manifest_problem({"version": 1, "stats": "x"})
        "field 'stage' missing"
    """
    if not isinstance(m, dict):
        return f"a JSON {type(m).__name__}, not an object"
    if m.get("version") != MANIFEST_VERSION:
        return f"version {m.get('version')!r}, expected {MANIFEST_VERSION}"
    for k, t in MANIFEST_FIELDS.items():
        if k not in m:
            return f"field {k!r} missing"
        if not isinstance(m[k], t) or isinstance(m[k], bool):
            return f"field {k!r} is {type(m[k]).__name__}, expected {t.__name__}"  # type: ignore[union-attr]
    if not _is_sha(m["key"]) or not _is_sha(m["code_hash"]):
        return "key / code_hash is not a sha256 of 64 hex digits"
    if not all(_is_sha(v) for v in m["code"].values()):
        return "a code file hash is not a sha256"
    if not all(isinstance(v, str) for v in m["versions"].values()):
        return "a library version is not a string"
    for field, sized in (("outs", True), ("deps", False)):
        if (why := _file_records(m, field, sized)) is not None:
            return why
    leaves = m["stats"].get("leaves", {})
    if not isinstance(leaves, dict):
        return "stats.leaves is not an object"
    if (why := _file_records({"stats.leaves": leaves}, "stats.leaves", True)) is not None:
        return why
    if stage is not None and m["stage"] != stage:
        return f"stage {m['stage']!r}, expected {stage!r}"
    if unit_id is not None and m["unit"] != unit_id:
        return f"unit {m['unit']!r}, expected {unit_id!r}"
    return None


def read_manifest(path: Path, stage: str | None = None, unit_id: str | None = None
                  ) -> dict[str, Any] | None:
    """The manifest, or None when missing or malformed (logged; the file is left alone).

    Reading never deletes: ``status`` only reads, and ``run`` removes the manifest of a unit
    it is about to redo, under the project lock.
    """
    try:
        text = path.read_text()
    except FileNotFoundError:
        return None
    except OSError as exc:
        log.warning("manifest %s unreadable (%s): treated as a miss", path, exc.strerror)
        return None
    try:
        m = json.loads(text)
    except ValueError as exc:
        log.warning("malformed manifest %s (not JSON: %s): treated as a miss", path, exc)
        return None
    why = manifest_problem(m, stage, unit_id)
    if why is not None:
        log.warning("malformed manifest %s (%s): treated as a miss", path, why)
        return None
    return m


#: Output suffixes that are leaves: never inputs, bytes not deterministic (Rerun files and
#: wall-clock timing measurements).
LEAF_SUFFIXES = (".rrd", ".timing.json")
#: A name part marking any other wall-clock leaf (``plan_time.timing.png``).
LEAF_MARK = ".timing."
#: A stage summary's key for wall-clock measurements (e.g. a real-time factor): moved to the
#: manifest's ``stats``, the one part of a manifest that differs between identical runs.
SUMMARY_STATS = "stats"


def is_leaf(rel: str) -> bool:
    """Whether an output is a leaf: never an input, recorded under ``stats.leaves``.

    Example:
        >>> [is_leaf(p) for p in ("a/x.rrd", "a/p.timing.json", "r/t.timing.png", "a/x.mcap")]
        [True, True, True, False]
    """
    return rel.endswith(LEAF_SUFFIXES) or LEAF_MARK in Path(rel).name


def build_manifest(parts: KeyParts, outs: Mapping[str, tuple[str, int]],
                   summary: Mapping[str, Any], duration_s: float) -> dict[str, Any]:
    """The manifest dict; everything but ``stats`` is identical for identical runs.

    Deterministic outputs go to ``outs``; leaves (``.rrd``, whose bytes hold time-based ids)
    are recorded under ``stats.leaves`` with the timings, so ``verify`` still re-hashes them.
    """
    leaves = {p: {"sha256": h, "size": s} for p, (h, s) in sorted(outs.items()) if is_leaf(p)}
    summary = dict(summary)
    measured = summary.pop(SUMMARY_STATS, {})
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
        "stats": {"duration_s": round(duration_s, 3), "leaves": leaves,
                  **({SUMMARY_STATS: dict(measured)} if measured else {})},
    }


def write_json_atomic(path: Path, obj: Any) -> None:
    """Write JSON to a temporary file in the same folder, fsync, rename into place."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + f".tmp-{os.getpid()}")
    data = json.dumps(obj, sort_keys=True, indent=1, allow_nan=False) + "\n"
    try:
        with open(tmp, "w") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            tmp.unlink(missing_ok=True)  # never leave a half-written manifest behind
        raise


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
