"""The one configuration file (``pipeline.toml``): load, validate, build each stage's Params.

Unknown keys are errors (parameters feed the cache key, so a typo must not pass silently).
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
import types
import typing
import zlib
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from pipeline.errors import ConfigError

CONFIG_NAME = "pipeline.toml"
TOP_LEVEL_KEYS = ("project", "stages", "layouts", "suites")
PROJECT_KEYS = ("default_suite",)
SUITE_KEYS = ("description", "activities", "matrix", "robustness_k", "robustness")
ACTIVITY_KEYS = ("name", "recording", "layout", "base", "planners", "table", "failure_policy",
                 "perturb")
#: Robustness runs: what a real site varies, each drawn uniformly within +- the bound, per
#: perturbed copy of an activity (``[suites.X] robustness = {...}`` overrides a bound).
ROBUSTNESS_DEFAULTS: dict[str, float] = {
    "pile_pos_m": 0.003,       # each pile brick / station tile: x, y
    "pile_yaw_deg": 1.0,       # ... and yaw
    "friction_rel": 0.2,       # each friction coefficient of the world, relative
    "goal_pos_m": 0.003,       # the whole wall / frame (setting-out tolerance): x, y
    "goal_yaw_deg": 0.25,      # ... and yaw about its first goal
    "input_ulp": 1.0,          # every pose entry of the instances nudged by up to this many ULP
}
#: Separates an activity's name from its perturbation number (``wall_l1-brick_demo_1~r3``).
PERTURB_SEP = "~r"
MATRIX_KEYS = ("recordings", "layouts", "base", "planners", "name_format", "table_rows",
               "table_columns")
DEFAULT_NAME_FORMAT = "{layout}-{recording}"
ACTIVITY_REQUIRED = ("name", "recording", "layout", "planners")


def find_root(start: Path | None = None) -> Path:
    """The nearest folder at or above ``start`` (default: cwd) holding ``pipeline.toml``."""
    here = (start or Path.cwd()).resolve()
    for d in (here, *here.parents):
        if (d / CONFIG_NAME).is_file():
            return d
    raise ConfigError(f"{CONFIG_NAME} not found in {here} or any parent folder")


def load(root: Path) -> dict[str, Any]:
    """Parse and structurally validate ``<root>/pipeline.toml``."""
    path = root / CONFIG_NAME
    try:
        cfg = tomllib.loads(path.read_text())
    except FileNotFoundError:
        raise ConfigError(f"{path}: file not found") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{path}: {exc}") from None
    _check_keys(cfg, TOP_LEVEL_KEYS, f"{path}")
    _check_keys(cfg.get("project", {}), PROJECT_KEYS, f"{path}: [project]")
    for name, suite in cfg.get("suites", {}).items():
        where = f"{path}: [suites.{name}]"
        if not isinstance(suite, Mapping):
            raise ConfigError(f"{where}: must be a table")
        _check_keys(suite, SUITE_KEYS, where)
        seen: set[str] = set()
        for i, act in enumerate(expand_suite(suite, where)):
            aw = f"{where} activity {i}"
            _check_keys(act, ACTIVITY_KEYS, aw)
            for k in ACTIVITY_REQUIRED:
                if k not in act:
                    raise ConfigError(f"{aw}: missing key {k!r}")
            if act["name"] in seen:
                raise ConfigError(f"{aw}: duplicate activity name {act['name']!r}")
            seen.add(act["name"])
            if act["layout"] not in cfg.get("layouts", {}):
                raise ConfigError(
                    f"{aw} ({act['name']}): unknown layout {act['layout']!r}; "
                    f"defined: {sorted(cfg.get('layouts', {}))}")
            if not isinstance(act["planners"], list) or not act["planners"]:
                raise ConfigError(f"{aw} ({act['name']}): 'planners' must be a non-empty list")
    return cfg


# ---------------------------------------------------------------- reading tables
# One validation path for every table of pipeline.toml (the file's own sections here, the
# stages' tables such as [layouts.<name>] in their params modules): each error is one line
# naming the file, the table and the problem.


def table_error(file: str | Path, where: str | None, problem: str) -> ConfigError:
    """The error for ``problem`` in table ``where`` of ``file``."""
    return ConfigError(file, where, problem)


def check_keys(table: Any, allowed: Sequence[str], where: str | None,
               file: str | Path = CONFIG_NAME) -> None:
    """Raise unless ``table`` is a table whose keys are all ``allowed``."""
    if not isinstance(table, Mapping):
        raise table_error(file, where, f"must be a table, got {type(table).__name__}")
    unknown = sorted(set(table) - set(allowed))
    if unknown:
        raise table_error(file, where, f"unknown key {unknown[0]!r}; allowed: {sorted(allowed)}")


def read_number(table: Mapping[str, Any], key: str, default: float, where: str, *,
                minimum: float | None = None, strict: bool = False,
                file: str | Path = CONFIG_NAME) -> float:
    """``table[key]`` (``default`` when absent) as a finite float, at least (with ``strict``:
    above) ``minimum``."""
    v = table.get(key, default)
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise table_error(file, where, f"{key} must be a number, got {v!r}")
    v = float(v)
    if minimum is not None and (v < minimum or (strict and v == minimum)):
        raise table_error(file, where,
                          f"{key} must be {'>' if strict else '>='} {minimum:g}, got {v:g}")
    return v


def read_int(table: Mapping[str, Any], key: str, default: int, where: str, minimum: int,
             file: str | Path = CONFIG_NAME) -> int:
    """``table[key]`` (``default`` when absent) as an integer >= ``minimum``."""
    v = table.get(key, default)
    if isinstance(v, bool) or not isinstance(v, int):
        raise table_error(file, where, f"{key} must be an integer, got {v!r}")
    if v < minimum:
        raise table_error(file, where, f"{key} must be >= {minimum}, got {v}")
    return v


def read_choice(table: Mapping[str, Any], key: str, default: str, options: Sequence[str],
                where: str, file: str | Path = CONFIG_NAME) -> str:
    """``table[key]`` (``default`` when absent), one of ``options``."""
    v = table.get(key, default)
    if v not in options:
        raise table_error(file, where, f"{key} must be one of {list(options)}, got {v!r}")
    return str(v)


def _check_keys(table: Mapping[str, Any], allowed: Sequence[str], where: str) -> None:
    """:func:`check_keys` for this module's places, which already begin with the file."""
    check_keys(table, allowed, None, where)


def expand_suite(suite: Mapping[str, Any], where: str) -> list[dict[str, Any]]:
    """A suite's explicit activities followed by its ``matrix`` entries expanded.

    A matrix entry is the product ``recordings x layouts``, each activity named by
    ``name_format`` (default ``"{layout}-{recording}"``) with the entry's ``base`` and
    ``planners``; ``table_rows`` / ``table_columns`` (parallel to recordings / layouts) tag the
    activities with their cell of the paper's Table I.
    """
    acts = [dict(a) for a in suite.get("activities", [])]
    for j, m in enumerate(suite.get("matrix", [])):
        mw = f"{where} matrix {j}"
        _check_keys(m, MATRIX_KEYS, mw)
        for k in ("recordings", "layouts", "planners"):
            if not isinstance(m.get(k), list) or not m[k]:
                raise ConfigError(f"{mw}: {k!r} must be a non-empty list")
        rows = m.get("table_rows")
        cols = m.get("table_columns")
        for key, lst, ref in (("table_rows", rows, "recordings"),
                              ("table_columns", cols, "layouts")):
            if lst is not None and len(lst) != len(m[ref]):
                raise ConfigError(f"{mw}: {key!r} must have one entry per item of {ref!r}")
        fmt = m.get("name_format", DEFAULT_NAME_FORMAT)
        for ri, rec in enumerate(m["recordings"]):
            for li, lay in enumerate(m["layouts"]):
                a: dict[str, Any] = {"name": fmt.format(recording=rec, layout=lay),
                                     "recording": rec, "layout": lay,
                                     "planners": list(m["planners"])}
                if "base" in m:
                    a["base"] = dict(m["base"])
                if rows is not None or cols is not None:
                    a["table"] = {"row": rows[ri] if rows else rec,
                                  "column": cols[li] if cols else lay}
                acts.append(a)
    return acts


def select_suite(cfg: Mapping[str, Any], suite: str | None, robustness_k: int | None = None
                 ) -> tuple[str, tuple[dict, ...]]:
    """The suite name and its activities (``suite=None`` takes ``project.default_suite``).

    With ``robustness_k`` K > 0 (or the suite's ``robustness_k`` key when the argument is
    None) every activity is followed by K perturbed copies (:func:`robustness_copies`).
    """
    name = suite or cfg.get("project", {}).get("default_suite", "default")
    suites = cfg.get("suites", {})
    if name not in suites:
        raise ConfigError(f"unknown suite {name!r}; defined: {sorted(suites)}")
    where = f"[suites.{name}]"
    acts = expand_suite(suites[name], where)
    k = suites[name].get("robustness_k", 0) if robustness_k is None else robustness_k
    if isinstance(k, bool) or not isinstance(k, int) or k < 0:
        raise ConfigError(f"{where}: robustness_k must be an integer >= 0, got {k!r}")
    bounds = dict(ROBUSTNESS_DEFAULTS)
    over = suites[name].get("robustness", {})
    _check_keys(over, tuple(ROBUSTNESS_DEFAULTS), f"{where}: robustness")
    for key, v in over.items():
        if isinstance(v, bool) or not isinstance(v, (int, float)) or v < 0:
            raise ConfigError(f"{where}: robustness.{key} must be a number >= 0, got {v!r}")
        bounds[key] = float(v)
    return name, tuple(a for act in acts for a in (act, *robustness_copies(act, k, bounds)))


def robustness_copies(activity: Mapping[str, Any], k: int, bounds: Mapping[str, float]
                      ) -> list[dict[str, Any]]:
    """K perturbed copies of an activity: ``<name>~r1 .. ~rK`` with a ``perturb`` table.

    The table holds ``of`` (the activity's name), ``k``, a ``seed`` derived from the name and k
    (CRC-32, so the same copy gets the same perturbation on every machine and run) and the
    bounds; the instances stage perturbs the poses, the simulate stage the friction. Each copy
    is its own chain of cached units. Copies are not Table I cells (``table`` is kept under
    ``perturb``).

    Example:
        >>> c = robustness_copies({"name": "w", "planners": ["p"]}, 2, {"pile_pos_m": 0.003})
        >>> [a["name"] for a in c], c[0]["perturb"]["seed"] != c[1]["perturb"]["seed"]
        (['w~r1', 'w~r2'], True)
    """
    out = []
    for i in range(1, k + 1):
        a = {key: v for key, v in activity.items() if key != "table"}
        a["name"] = f"{activity['name']}{PERTURB_SEP}{i}"
        a["perturb"] = {"of": str(activity["name"]), "k": i,
                        "seed": zlib.crc32(f"{activity['name']}{PERTURB_SEP}{i}".encode()),
                        "table": dict(activity.get("table", {})), **dict(bounds)}
        out.append(a)
    return out


#: Folder of the recordings activities name (``recordings/<name>/``).
RECORDINGS_DIR = "recordings"


def check_recordings(root: Path, suite: str, activities: Sequence[Mapping[str, Any]]) -> None:
    """Every activity's ``recording`` names a folder under ``recordings/`` (in a project that
    has that folder; stages registered without ingest may run on others).

    Raises:
        ConfigError: naming the suite, the activity and the recordings that exist.
    """
    rec_dir = root / RECORDINGS_DIR
    if not rec_dir.is_dir():
        return
    for i, act in enumerate(activities):
        rec = act.get("recording")
        if not isinstance(rec, str) or not rec or "/" in rec or rec in (".", "..") \
                or not (rec_dir / rec).is_dir():
            have = sorted(p.name for p in rec_dir.iterdir() if p.is_dir())
            raise ConfigError(f"{root / CONFIG_NAME}: [suites.{suite}] activity {i} "
                              f"({act.get('name')}): recording {rec!r} is not a folder in "
                              f"{RECORDINGS_DIR}/; recordings: {have}")


def build_params(params_cls: type, section: Mapping[str, Any] | None, where: str) -> Any:
    """Instantiate a frozen Params dataclass from a config table, checking keys and types."""
    section = dict(section or {})
    if not dataclasses.is_dataclass(params_cls):
        if section:
            raise ConfigError(f"{where}: this stage takes no parameters")
        return None
    hints = typing.get_type_hints(params_cls)
    fields = {f.name: f for f in dataclasses.fields(params_cls)}
    unknown = sorted(set(section) - set(fields))
    if unknown:
        raise ConfigError(f"{where}: unknown key {unknown[0]!r}; allowed: {sorted(fields)}")
    kwargs = {}
    for key, value in section.items():
        kwargs[key] = _coerce(value, hints[key], f"{where}.{key}")
    try:
        return params_cls(**kwargs)
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"{where}: {exc}") from None


def _coerce(value: Any, hint: Any, where: str) -> Any:
    origin = typing.get_origin(hint)
    args = typing.get_args(hint)
    if hint is Any:
        return value
    if origin in (typing.Union, types.UnionType):
        errors = []
        for a in args:
            if a is type(None):
                if value is None:
                    return None
                continue
            try:
                return _coerce(value, a, where)
            except ConfigError as exc:
                errors.append(str(exc))
        raise ConfigError(errors[0] if errors else f"{where}: invalid value {value!r}")
    if origin is typing.Literal:
        if value not in args:
            raise ConfigError(f"{where}: {value!r} is not one of {list(args)}")
        return value
    if origin is tuple:
        if not isinstance(value, (list, tuple)):
            raise ConfigError(f"{where}: expected a list, got {type(value).__name__}")
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_coerce(v, args[0], where) for v in value)
        if args and len(args) != len(value):
            raise ConfigError(f"{where}: expected {len(args)} values, got {len(value)}")
        return tuple(_coerce(v, a, where) for v, a in zip(value, args or [Any] * len(value),
                                                            strict=True))
    if hint is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"{where}: expected a number, got {value!r}")
        return float(value)
    if hint is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{where}: expected an integer, got {value!r}")
        return value
    if hint is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{where}: expected true/false, got {value!r}")
        return value
    if hint is str:
        if not isinstance(value, str):
            raise ConfigError(f"{where}: expected a string, got {value!r}")
        return value
    if dataclasses.is_dataclass(hint) and isinstance(hint, type):
        if not isinstance(value, Mapping):
            raise ConfigError(f"{where}: expected a table")
        return build_params(hint, value, where)
    return value


def params_dict(params: Any) -> dict[str, Any]:
    """Params as a plain dict (for the cache key and metadata)."""
    if params is None:
        return {}
    return dataclasses.asdict(params)
