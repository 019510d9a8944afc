"""Pure core of the segment stage: constant-screw segmentation, key segments, guiding poses.

Arrays and frozen dataclasses in and out; no files, no globals. ``source`` arguments are only
labels for error messages (the shell passes the input file's path).

Example:
    Two straight moves at a right angle, 90 Hz:

    >>> from stages.common import se3
    >>> t = np.arange(181) / 90.0
    >>> xy = np.where(t[:, None] <= 1.0, [[1.0, 0.0]] * t[:, None],
    ...               [[1.0, 0.0]] + [[0.0, 1.0]] * (t[:, None] - 1.0)) * 0.3
    >>> T = se3.make_T(np.eye(3), np.c_[xy, np.zeros(181)])
    >>> segs, kept, stats = segment_trajectory(t, T, Params())
    >>> [(s.start_index, s.end_index, s.kind) for s in segs]
    [(0, 92, 'translation'), (92, 180, 'translation')]
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np
from numpy.typing import NDArray

from pipeline.errors import InputError
from stages.common import screw, se3
from stages.common import task as kinds
from stages.segment import kernels
from stages.segment.model import GuidingGroup, Roi, Segment, Segmentation
from stages.segment.params import Params

Array = NDArray[np.float64]


def pose_arrays(T_world_obj: Array) -> tuple[Array, Array, Array]:
    """Contiguous positions (N, 3), quaternions wxyz (N, 4) and rotations (N, 3, 3): what the
    kernels take."""
    R = np.ascontiguousarray(T_world_obj[:, :3, :3])
    P = np.ascontiguousarray(T_world_obj[:, :3, 3])
    Q = np.ascontiguousarray(se3.quat_wxyz_from_R(R))
    return P, Q, R


def _cost_mode(params: Params) -> int:
    return (kernels.COST_POSITION if params.nearest_cost == "position"
            else kernels.COST_POSITION_PLUS_CHORDAL)


def kernel_criteria(params: Params) -> kernels.Criteria:
    """The kernels' :class:`~stages.segment.kernels.Criteria` from the stage's parameters
    (typed as numba compiles them: floats, ints and bools)."""
    return kernels.Criteria(
        float(params.max_pos_m), float(params.max_rot_chordal), float(params.min_dt_step),
        float(params.nearest_tol_m), float(params.nearest_bracket_tol), _cost_mode(params),
        int(params.nearest_coarse_steps), bool(params.require_t_increase),
        params.close_at == "last_passing", not params.stagnation_at_end)


def kernel_fast_options(params: Params) -> kernels.FastOptions:
    """The fast strategy's :class:`~stages.segment.kernels.FastOptions`."""
    return kernels.FastOptions(int(params.fast_watch), float(params.fast_watch_margin),
                               int(params.fast_watch_max), int(params.fast_exact_below),
                               float(params.fast_tail_m))


def check_motion(t_s: Array, T_world_obj: Array, params: Params,
                 source: str = "<arrays>") -> None:
    """Raise :class:`InputError` for input that cannot be segmented.

    Checks shapes, finite rigid poses, strictly increasing times, at least
    ``params.min_samples`` samples, and that the object moves at least
    ``stationary_pos_m`` or ``stationary_chordal`` away from its first pose.
    """
    t_s = np.asarray(t_s, dtype=float)
    T = np.asarray(T_world_obj, dtype=float)
    if t_s.ndim != 1 or T.shape != (t_s.shape[0], 4, 4):
        raise InputError(source, "T_world_obj",
                         f"expected t_s (N,) and T_world_obj (N, 4, 4), got {t_s.shape} and "
                         f"{T.shape}")
    n = t_s.shape[0]
    if n < params.min_samples:
        raise InputError(source, "T_world_obj",
                         f"too short to segment: {n} samples, at least {params.min_samples} "
                         "needed (stages.segment.min_samples)")
    try:
        se3.check_pose(T, "T_world_obj")
    except ValueError as exc:
        raise InputError(source, "T_world_obj", str(exc)) from exc
    if not np.all(np.isfinite(t_s)) or np.any(np.diff(t_s) <= 0):
        bad = int(np.argmax(~(np.diff(t_s) > 0))) + 1 if n > 1 else 0
        raise InputError(source, f"t_s[{bad}]", "sample times must be finite and strictly "
                         "increasing")
    d_pos = se3.position_distance(T[:1], T).max()
    d_rot = se3.chordal_distance(T[:1], T).max()
    if d_pos < params.stationary_pos_m and d_rot < params.stationary_chordal:
        raise InputError(source, "T_world_obj",
                         f"stationary recording: the object moves at most {d_pos * 1e3:.2f} mm "
                         f"and {d_rot:.4f} chordal from its first pose (below "
                         f"stationary_pos_m = {params.stationary_pos_m} m and "
                         f"stationary_chordal = {params.stationary_chordal})")


def prefilter_steps(T_world_obj: Array, params: Params, t_s: Array | None = None
                    ) -> dict[str, Any]:
    """The pre-filter's position [m] and chordal steps, and the noise they come from.

    With ``params.prefilter_rule == "noise"`` both fixed steps are multiplied by one scale
    ``s = max(1, f sigma_p / prefilter_pos_m, f sigma_r / prefilter_chordal)`` (``f =
    prefilter_noise_factor``; the tracking noise ``sigma_p``, ``sigma_r`` estimated from the
    recording by :func:`stages.segment.noise.estimate_noise`; ``t_s`` None = evenly spaced
    samples): both steps grow together, so a pose kept for its rotation is not closer, in
    noise units, than one kept for its translation.

    Example:
        >>> T = np.stack([se3.trans(0.001 * k, 0.0, 0.0) for k in range(50)])
        >>> steps = prefilter_steps(T, Params())
        >>> steps["prefilter_pos_m"], steps["prefilter_chordal"], steps["position_noise_m"]
        (0.005, 0.01, 0.0)
    """
    from stages.segment.noise import estimate_noise

    T = np.asarray(T_world_obj, dtype=float)
    t = np.arange(T.shape[0], dtype=float) if t_s is None else np.asarray(t_s, dtype=float)
    out: dict[str, Any] = {"prefilter_rule": params.prefilter_rule,
                           "prefilter_pos_m": params.prefilter_pos_m,
                           "prefilter_chordal": params.prefilter_chordal}
    if params.prefilter_rule == "noise":
        noise = estimate_noise(t, T)
        out.update(noise)
        f = params.prefilter_noise_factor
        scale = max(1.0, f * noise["position_noise_m"] / params.prefilter_pos_m,
                    f * noise["rotation_noise_chordal"] / params.prefilter_chordal)
        out["prefilter_scale"] = scale
        out["prefilter_pos_m"] = params.prefilter_pos_m * scale
        out["prefilter_chordal"] = params.prefilter_chordal * scale
    return out


def segment_boundaries(T_world_obj: Array, params: Params, t_s: Array | None = None
                       ) -> tuple[NDArray[np.int64], NDArray[np.int64], int]:
    """Run the greedy segmentation; no input checks (see :func:`check_motion`).

    Args:
        T_world_obj: (N, 4, 4) poses.
        params: thresholds and mode.
        t_s: (N,) times for the noise estimate of the pre-filter (None: evenly spaced).

    Returns:
        ``(ends, kept_index, nearest_calls)``: segment end indices into the *original*
        samples, the samples the pre-filter kept, and how many nearest-pose searches ran.
    """
    P, Q, R = pose_arrays(np.asarray(T_world_obj, dtype=float))
    if params.prefilter:
        steps = prefilter_steps(T_world_obj, params, t_s)
        kept = kernels.prefilter(P, Q, steps["prefilter_pos_m"], steps["prefilter_chordal"])
    else:
        kept = np.arange(P.shape[0], dtype=np.int64)
    Pk, Qk, Rk = (np.ascontiguousarray(a[kept]) for a in (P, Q, R))
    cr = kernel_criteria(params)
    if params.mode == "faithful":
        ends, calls = kernels.segment_faithful(Pk, Qk, Rk, cr)
    else:
        ends, calls = kernels.segment_fast(Pk, Qk, Rk, cr, kernel_fast_options(params))
    return kept[ends], kept, int(calls)


def segment_fits(T_world_obj: Array, starts: NDArray[np.int64], ends: NDArray[np.int64],
                 params: Params) -> Array:
    """Largest position [m] and angle [rad] deviation of each segment's samples from its ScLERP.

    The nearest pose is searched with the method's coarse-to-fine search run to a bracket of
    ``params.fit_bracket_tol`` (no early stop), minimising ``params.nearest_cost``; every
    demonstration sample from ``start`` to ``end`` counts, not only the pre-filtered ones.

    Returns:
        (S, 2): ``fit_pos_m``, ``fit_angle_rad`` per segment.

    Example:
        >>> T = np.stack([se3.trans(0.01 * k, 0.0, 0.0) for k in range(5)])
        >>> T[2, 1, 3] = 0.003  # one sample 3 mm off the line
        >>> segment_fits(T, np.array([0]), np.array([4]), Params()).round(6).tolist()
        [[0.003, 0.0]]
    """
    P, Q, R = pose_arrays(np.asarray(T_world_obj, dtype=float))
    res = kernels.fit_many(P, Q, R, np.asarray(starts, dtype=np.int64),
                           np.asarray(ends, dtype=np.int64), _cost_mode(params),
                           params.nearest_coarse_steps, params.fit_bracket_tol)
    res[:, 1] = 4.0 * np.arcsin(np.clip(res[:, 1] / 2.0, 0.0, 1.0))
    return res


def make_segments(t_s: Array, T_world_obj: Array, ends: NDArray[np.int64],
                  params: Params) -> list[Segment]:
    """Segments (screw parameters and fit) from the end indices of the greedy."""
    ends = np.asarray(ends, dtype=np.int64)
    starts = np.r_[0, ends[:-1]].astype(np.int64)
    sc = screw.screws_between(T_world_obj[starts], T_world_obj[ends],
                              translation_tol_rad=params.kind_translation_tol_rad,
                              rotation_tol_m=params.kind_rotation_tol_m)
    fits = segment_fits(T_world_obj, starts, ends, params)
    return [Segment(
        index=i, start_index=int(a), end_index=int(b), start_time_s=float(t_s[a]),
        end_time_s=float(t_s[b]), T_world_start=T_world_obj[a].copy(),
        T_world_end=T_world_obj[b].copy(), w=sc["w"][i], m=sc["m"][i], h=float(sc["h"][i]),
        theta=float(sc["theta"][i]), kind=str(sc["kind"][i]), fit_pos_m=float(fits[i, 0]),
        fit_angle_rad=float(fits[i, 1]),
    ) for i, (a, b) in enumerate(zip(starts, ends, strict=True))]


def segment_trajectory(t_s: Array, T_world_obj: Array, params: Params,
                       source: str = "<arrays>") -> tuple[list[Segment], NDArray[np.int64],
                                                          dict[str, Any]]:
    """Segment a pose trajectory into constant screw motions (docs/method.md section 2).

    Args:
        t_s: (N,) sample times [s], strictly increasing.
        T_world_obj: (N, 4, 4) object poses.
        params: thresholds and mode.
        source: label for error messages.

    Returns:
        ``(segments, kept_index, stats)``; ``stats`` holds ``nearest_calls``, ``n_samples``,
        ``n_kept``, ``n_segments``, ``mode`` and, with the pre-filter, the steps it used
        (``prefilter_pos_m``, ``prefilter_chordal``, ``prefilter_rule``) and with the noise
        rule the estimate (``position_noise_m``, ``rotation_noise_chordal``,
        ``noise_samples``); no timings: artifacts must be deterministic.

    Raises:
        InputError: too short, stationary, or not a valid pose trajectory.
    """
    t_s = np.asarray(t_s, dtype=float)
    T_world_obj = np.asarray(T_world_obj, dtype=float)
    check_motion(t_s, T_world_obj, params, source)
    ends, kept, calls = segment_boundaries(T_world_obj, params, t_s)
    segments = make_segments(t_s, T_world_obj, ends, params)
    stats: dict[str, Any] = {"mode": params.mode, "n_samples": int(t_s.shape[0]),
                             "n_kept": int(kept.shape[0]), "n_segments": len(segments),
                             "nearest_calls": calls}
    if params.prefilter:
        stats.update(prefilter_steps(T_world_obj, params, t_s))
    return segments, kept, stats


def make_rois(T_world_objects: Mapping[str, Array], task_kind: str, params: Params) -> list[Roi]:
    """Regions of interest around the objects (fixed radius per kind, or the scale mode).

    Example:
        >>> rois = make_rois({"O1": se3.trans(0, 0, 0), "O2": se3.trans(1, 0, 0)}, "brick",
        ...                  Params(roi_mode="scale", roi_scale_alpha=0.4))
        >>> [(r.object_id, r.radius_m) for r in rois]
        [('O1', 0.4), ('O2', 0.4)]
    """
    ids = list(T_world_objects)
    centers = {j: np.asarray(T_world_objects[j], dtype=float)[:3, 3].copy() for j in ids}
    if params.roi_mode == "scale":
        if len(ids) < 2:
            raise ValueError("roi_mode 'scale' needs at least two objects")
        dmin = min(float(np.linalg.norm(centers[a] - centers[b]))
                   for i, a in enumerate(ids) for b in ids[i + 1:])
        radius = params.roi_scale_alpha * dmin
    else:
        radius = kinds.task_kind(task_kind).of(params, "roi_radius_{}_m")
    return [Roi(object_id=j, center_m=centers[j], radius_m=float(radius)) for j in ids]


def guiding_groups(sparse_index: NDArray[np.int64], T_world_obj: Array,
                   T_world_objects: Mapping[str, Array], rois: list[Roi],
                   source: str = "<arrays>") -> list[GuidingGroup]:
    """Key segments: the sparse poses inside each object's ROI, stored relative to the object.

    Walks the sparse poses in time order. A pose inside the current group's ROI stays in it
    unless it is also inside the ROI of an unused object that is nearer; a pose outside the
    current ROI closes the group; a pose inside the ROI of an unused object (the nearest one
    if several) opens that object's group. Poses outside every ROI are dropped. Each object
    gets at most one group, and each group carries its object id (not its list position).

    Raises:
        InputError: the sparse poses never enter some object's ROI.

    Example:
        >>> T = np.stack([se3.trans(x, 0, 0) for x in (0.0, 0.1, 0.5, 0.9, 1.0)])
        >>> objs = {"O1": T[0], "O2": T[-1]}
        >>> gs = guiding_groups(np.arange(5), T, objs, make_rois(objs, "brick", Params()))
        >>> [(g.object_id, g.sample_index.tolist(), g.T_obj_G[:, 0, 3].round(3).tolist())
        ...  for g in gs]
        [('O1', [0, 1], [0.0, 0.1]), ('O2', [3, 4], [-0.1, 0.0])]
    """
    by_id = {r.object_id: r for r in rois}
    P = np.asarray(T_world_obj, dtype=float)[:, :3, 3]
    used: set[str] = set()
    current: str | None = None
    members: dict[str, list[int]] = {}
    order: list[str] = []
    for k in (int(i) for i in sparse_index):
        d = {j: float(np.linalg.norm(P[k] - r.center_m)) for j, r in by_id.items()}
        inside = [j for j in by_id if d[j] <= by_id[j].radius_m]
        candidates = [j for j in inside if j not in used or j == current]
        best = min(candidates, key=lambda j: d[j]) if candidates else None
        if best != current and current is not None:
            used.add(current)
            current = None
        if best is not None:
            if current is None:
                current = best
                members[best] = []
                order.append(best)
            members[best].append(k)
    missing = [j for j in by_id if j not in members]
    if missing:
        j = missing[0]
        closest = min(float(np.linalg.norm(P[int(k)] - by_id[j].center_m)) for k in sparse_index)
        raise InputError(source, f"ROI of {j}",
                         f"the demonstration never enters the region of interest of {j} "
                         f"(radius {by_id[j].radius_m:.3f} m around "
                         f"{np.round(by_id[j].center_m, 3).tolist()}); its closest segment "
                         f"pose is {closest:.3f} m away")
    groups = []
    for j in order:
        idx = np.array(members[j], dtype=np.int64)
        T_obj_world = se3.inv(np.asarray(T_world_objects[j], dtype=float))
        groups.append(GuidingGroup(object_id=j, T_obj_G=T_obj_world @ T_world_obj[idx],
                                   sample_index=idx))
    return groups


def segment_demonstration(
    name: str,
    task_kind: str,
    t_s: Array,
    T_world_obj: Array,
    T_world_objects: Mapping[str, Array],
    params: Params,
    source: str = "<arrays>",
) -> Segmentation:
    """The whole stage core: segments, ROIs, guiding-pose groups.

    Args:
        name: recording name.
        task_kind: ``"brick"`` or ``"tile"`` (selects the fixed ROI radius).
        t_s: (N,) times [s].
        T_world_obj: (N, 4, 4) object poses.
        T_world_objects: the task instance, ``{"O1": T_world_O1, "O2": T_world_O2}``.
        params: stage parameters.
        source: label for error messages (the input file).
    """
    T_world_obj = np.asarray(T_world_obj, dtype=float)
    segments, kept, stats = segment_trajectory(t_s, T_world_obj, params, source)
    objs = {j: np.asarray(T, dtype=float) for j, T in T_world_objects.items()}
    rois = make_rois(objs, task_kind, params)
    sparse = np.array([segments[0].start_index] + [s.end_index for s in segments],
                      dtype=np.int64)
    groups = guiding_groups(sparse, T_world_obj, objs, rois, source)
    stats = dict(stats, n_guiding_poses=int(sum(g.T_obj_G.shape[0] for g in groups)))
    return Segmentation(name=name, segments=segments, groups=groups, rois=rois,
                        T_world_objects=objs, kept_index=kept, stats=stats)
