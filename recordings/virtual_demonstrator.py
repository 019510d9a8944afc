"""The virtual demonstrator: regenerates the bundled (synthetic) VR recordings.

There is no VR rig in this project, so the eight bundled demonstrations (four bricks, four
ceiling tiles, like the paper's Demo 1-4) are made by this seeded script the way a person in
VR would make them, and written in the formats real VR tools export:

* **Motion**: minimum-jerk submovements (Flash & Hogan) between via-poses; each submovement
  is one constant screw, ``T(t) = T_0 prod_k exp(s_k(t) xi_k)`` with
  ``s(tau) = 10 tau^3 - 15 tau^4 + 6 tau^5`` and ``xi_k = log(T_{k-1}^-1 T_k)``; consecutive
  submovements may overlap a little (blending), which is how people chain movements.
  Hesitations (pauses), corrections (an overshoot and a return) and a different style per
  demonstration (speed, path height, approach direction and angle, tilt and yaw for tiles).
* **Hand**: physiological tremor (three sinusoids at 8-12 Hz, slowly modulated, peak about
  0.5-1 mm, a quarter of that in the careful final phases), tracking noise (about 0.1 mm,
  0.02 degrees). Only while the object is held: before the grasp and after the release the
  engine's object lies still and its pose repeats exactly.
* **Headset**: 72 or 90 Hz with timing jitter, occasional dropped frames and short bursts of
  them, the occasional repeated frame, random quaternion signs.
* **Task geometry**: bricks 0.1016 x 0.0508 x 0.0508 m from a pile to beside / on top of a
  reference brick, set down the way a bricklayer does it next to a neighbour: lifted
  vertically clear of the pile, carried over the top, brought in right above the target with
  the bottom face about 3-4 cm above the neighbours' tops, then lowered vertically (the last
  9 cm) and released just above the support, so the constant-screw segments extracted from
  the take keep clear of the neighbouring bricks even where they cut the path's corners;
  tiles 0.302 x 0.302 x 0.014 m from a stand up through a T-bar frame
  (``stages.common.ceiling``): lift, yaw about 45 degrees and tilt about 40 degrees about the
  tile's own x axis so its section fits the opening's diagonal, slide up along the tile
  plane, level by rotating about the (lowest) trailing edge above the webs, rise to 40 mm
  above the webs and yaw back, lower between the webs and release just above the flanges
  (it drops onto them).
* **Formats**: Unity / Quest logs, Unreal CSV (rotator and quaternion), generic CSV (mm and
  ms, Y up; and a headerless one), TUM and an MCAP with ROS 2 ``geometry_msgs/PoseStamped``.

Run ``python recordings/virtual_demonstrator.py`` to rewrite every recording folder; the output
depends only on the seeds below (``--check`` compares instead of writing). On one machine a re-run
is byte-identical; across machines (other CPUs, other numpy/scipy builds) the last bit of a float
may differ, so ``--check`` and the tests compare the *decoded values*: text numbers within one
unit of their last printed digit, MCAP poses within 1e-12 (see :func:`compare_files`).
Positions are in the canonical world frame of the Panda base (right-handed, Z up, metres): the
robot stands at the origin facing +x.
"""

from __future__ import annotations

import argparse
import datetime as dt
import io
import re
import sys
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from stages.common import se3
from stages.common.ceiling import CeilingFrameSpec, seat_poses
from stages.ingest.frames import (
    axis_map_matrix,
    convert_positions,
    convert_quat_wxyz,
    quat_wxyz_to_unreal_rotator,
)

Array = NDArray[np.float64]

HERE = Path(__file__).resolve().parent
BRICK_SIZE_M = (0.1016, 0.0508, 0.0508)
TILE_SIZE_M = (0.302, 0.302, 0.014)
#: Gap between neighbouring bricks [m] (mortar joint) and between courses.
BRICK_GAP_M = 0.010
COURSE_GAP_M = 0.002
#: Held-object tremor is scaled by this in the careful final phases.
FINE_TREMOR_SCALE = 0.25
#: Clearances [m] the demonstrator keeps around the frame when crossing it.
TILE_BELOW_CLEAR_M = 0.03
TILE_ABOVE_WEB_CLEAR_M = 0.012
#: The levelled tile is turned back (yaw) this far above the webs [m]: a constant-screw
#: segment may merge the turn with up to ~15 mm (segment max_pos_m) of the descent after it.
TILE_HOVER_CLEAR_M = 0.04
#: The transport's apex is at least this far above the lifted brick [m].
APEX_OVER_LIFT_M = 0.03
#: Release height above the support [m]: the object drops this far when let go.
RELEASE_DROP_M = 0.0015


def min_jerk(tau: Array) -> Array:
    """Minimum-jerk profile ``10 tau^3 - 15 tau^4 + 6 tau^5`` on [0, 1] (clipped outside).

    Example:
        >>> min_jerk(np.array([0.0, 0.5, 1.0, 2.0])).tolist()
        [0.0, 0.5, 1.0, 1.0]
    """
    x = np.clip(tau, 0.0, 1.0)
    return x**3 * (10.0 - 15.0 * x + 6.0 * x * x)


def rot_about_line(point: Array, axis: Array, angle_rad: float) -> Array:
    """(4, 4) rotation by ``angle_rad`` about the line through ``point`` along unit ``axis``."""
    R = se3.exp_so3(np.asarray(axis, dtype=float) * angle_rad)
    return se3.make_T(R, point - R @ point)


@dataclass(frozen=True)
class Leg:
    """One minimum-jerk submovement to ``T_target`` (world frame).

    Attributes:
        T_target: (4, 4) the via-pose reached at the end of the leg.
        duration_s: its duration.
        pause_s: hesitation after it (the hand holds still, tremor continues).
        fine: careful phase (reduced tremor).
        overlap_s: the leg starts this long before the previous one ends (blending).
    """

    T_target: Array
    duration_s: float
    pause_s: float = 0.0
    fine: bool = False
    overlap_s: float = 0.0


@dataclass(frozen=True)
class Style:
    """How one virtual person demonstrates.

    Attributes:
        seed: random seed of everything stochastic.
        rate_hz: headset frame rate (72 or 90).
        speed: > 1 faster, < 1 slower.
        tremor_mm: peak tremor amplitude [mm].
        noise_mm: tracking noise standard deviation [mm].
        noise_deg: tracking noise standard deviation [deg].
        jitter_ms: frame timing jitter standard deviation [ms].
        drop_prob: probability that a frame is missing.
        burst_prob: probability that a burst of 2-4 frames is missing.
        repeat_prob: probability that the logger repeats the previous pose.
        flip_prob: probability of a quaternion written with the opposite sign.
    """

    seed: int
    rate_hz: float
    speed: float = 1.0
    tremor_mm: float = 0.7
    noise_mm: float = 0.1
    noise_deg: float = 0.02
    jitter_ms: float = 0.4
    drop_prob: float = 0.004
    burst_prob: float = 0.0015
    repeat_prob: float = 0.0
    flip_prob: float = 0.0


@dataclass(frozen=True, eq=False)
class Take:
    """A generated demonstration (canonical frame) before it is written to a format."""

    t_s: Array
    T_world_obj: Array
    held: NDArray[np.bool_]


@dataclass(frozen=True, eq=False)
class DemoSpec:
    """One bundled recording: its task, its person and its export format."""

    name: str
    kind: str
    style: Style
    writer: str
    description: str
    params: dict = field(default_factory=dict)


# ----------------------------------------------------------------------------- motion
def plan_times(legs: list[Leg], t_start_s: float) -> list[tuple[float, float]]:
    """(start, end) time of each leg, honouring pauses and overlaps."""
    out, t = [], t_start_s
    for leg in legs:
        t0 = max(t - leg.overlap_s, t_start_s)
        out.append((t0, t0 + leg.duration_s))
        t = t0 + leg.duration_s + leg.pause_s
    return out


def evaluate(T_start: Array, legs: list[Leg], times: list[tuple[float, float]],
             t_s: Array) -> Array:
    """Superpose the legs' minimum-jerk screw submovements at the times ``t_s``."""
    T = np.broadcast_to(T_start, (len(t_s), 4, 4)).copy()
    T_prev = T_start
    for leg, (t0, t1) in zip(legs, times, strict=True):
        xi = se3.log6(se3.inv(T_prev) @ leg.T_target)
        s = min_jerk((t_s - t0) / (t1 - t0))
        T = T @ se3.exp6(s[:, None] * xi[None, :])
        T_prev = leg.T_target
    return T


def tremor(t_s: Array, rng: np.random.Generator, peak_m: float) -> Array:
    """(N, 3) physiological tremor: three 8-12 Hz sinusoids per axis, slowly modulated."""
    out = np.zeros((len(t_s), 3))
    for axis in range(3):
        f = rng.uniform(8.0, 12.0, 3)
        ph = rng.uniform(0.0, 2.0 * np.pi, 3)
        a = rng.uniform(0.5, 1.0, 3)
        mod = 1.0 + 0.3 * np.sin(2 * np.pi * rng.uniform(0.2, 0.5) * t_s + rng.uniform(0, 6.3))
        out[:, axis] = mod * sum(a[i] * np.sin(2 * np.pi * f[i] * t_s + ph[i]) for i in range(3))
    return out * (peak_m / max(np.abs(out).max(), 1e-12))


def sample_times(duration_s: float, style: Style, rng: np.random.Generator
                 ) -> tuple[Array, NDArray[np.bool_]]:
    """Headset frame times with jitter and dropped frames; mask of repeated-pose frames."""
    dt_s = 1.0 / style.rate_hz
    n = int(duration_s * style.rate_hz) + 1
    jitter = np.clip(rng.normal(0.0, style.jitter_ms * 1e-3, n), -0.3 * dt_s, 0.3 * dt_s)
    t = np.arange(n) * dt_s + jitter
    t[0] = 0.0
    keep = rng.random(n) >= style.drop_prob
    for start in np.flatnonzero(rng.random(n) < style.burst_prob):
        keep[start:start + int(rng.integers(2, 5))] = False
    keep[:3] = True
    keep[-3:] = True
    repeat = rng.random(n) < style.repeat_prob
    repeat[:3] = False
    return t[keep], repeat[keep]


def perform(T_start: Array, legs: list[Leg], T_rest: Array, style: Style, hold_before_s: float,
            hold_after_s: float) -> Take:
    """Act out a demonstration: still object, grasp, legs (held), release, still object.

    Args:
        T_start: (4, 4) the object's initial pose (O1).
        legs: the held motion.
        T_rest: (4, 4) where the object comes to rest after the release.
        style: the person.
        hold_before_s: the object lies still this long before the grasp.
        hold_after_s: and this long after the release.
    """
    rng = np.random.default_rng(style.seed)
    legs = [Leg(lg.T_target, lg.duration_s / style.speed, lg.pause_s / style.speed, lg.fine,
                lg.overlap_s / style.speed) for lg in legs]
    times = plan_times(legs, hold_before_s)
    t_release = times[-1][1] + legs[-1].pause_s
    duration = t_release + hold_after_s
    t, repeat = sample_times(duration, style, rng)
    held = (t >= hold_before_s) & (t < t_release)
    T = evaluate(T_start, legs, times, t)
    # Hand noise on held samples: tremor (reduced in fine phases) + tracking noise.
    fine = np.zeros(len(t), dtype=bool)
    for lg, (t0, t1) in zip(legs, times, strict=True):
        if lg.fine:
            fine |= (t >= t0) & (t <= t1 + lg.pause_s)
    scale = np.where(fine, FINE_TREMOR_SCALE, 1.0)[:, None]
    dp = tremor(t, rng, style.tremor_mm * 1e-3) * scale
    dp += rng.normal(0.0, style.noise_mm * 1e-3, (len(t), 3)) * scale
    dw = rng.normal(0.0, np.radians(style.noise_deg), (len(t), 3)) * scale
    dw += tremor(t, rng, np.radians(0.04)) * scale
    T_noisy = T.copy()
    T_noisy[:, :3, 3] += dp
    T_noisy[:, :3, :3] = se3.exp_so3(dw) @ T[:, :3, :3]
    T = np.where(held[:, None, None], T_noisy, T)
    T[t >= t_release] = T_rest
    T[t < hold_before_s] = T_start
    # The logger sometimes writes the previous frame's pose again (with its own time).
    for k in np.flatnonzero(repeat & held):
        T[k] = T[k - 1]
    return Take(t, T, held)


# ----------------------------------------------------------------------------- tasks
def brick_demo(p: dict, style: Style) -> tuple[Take, dict]:
    """A brick from the top of a pile to beside / on top of a reference brick."""
    l, b, h = BRICK_SIZE_M
    px, py = p["pile_xy"]
    T_O1 = se3.trans(px, py, 2.5 * h) @ se3.rot_z(np.radians(p["pile_yaw_deg"]))
    T_ref = se3.trans(*p["ref_xyz"]) @ se3.rot_z(np.radians(p["wall_yaw_deg"]))
    T_O2 = T_ref @ se3.trans(*p["offset_in_ref"])
    d = np.array([np.cos(np.radians(p["approach_deg"])), np.sin(np.radians(p["approach_deg"])),
                  0.0])

    def at(T: Array, dxyz: Array, dyaw_deg: float = 0.0, tilt_deg: float = 0.0) -> Array:
        R = se3.rot_z(np.radians(dyaw_deg)) @ se3.rot_x(np.radians(tilt_deg))
        out = T @ R
        out[:3, 3] = T[:3, 3] + dxyz
        return out

    lift = p["lift_m"]
    yaw_change = float(np.degrees(se3.log_so3(T_O1[:3, :3].T @ T_O2[:3, :3])[2]))
    # The brick is set down the way a bricklayer does it next to a neighbour: it comes in
    # above the target with its bottom face clear of the neighbouring bricks' tops, stops
    # right above its place and is lowered (nearly) vertically over the last few cm. The
    # descent is long enough that a constant-screw approximation of the path (which cuts the
    # corner above the target by up to the segmentation tolerance) still keeps the brick
    # above the neighbours while it overlaps them.
    above = p["above_m"]
    pre = -p["approach_back_m"] * d + np.array([0.0, 0.0, above + p["pre_rise_m"]])
    apex = 0.5 * (T_O1[:3, 3] + T_O2[:3, 3] + pre) + np.array([0.0, 0.0, p["apex_m"]])
    # over the top: above both the lifted brick and the target (the pile may be the higher)
    apex[2] = max(T_O2[2, 3] + p["apex_m"], T_O1[2, 3] + lift + APEX_OVER_LIFT_M)
    T_apex = T_O1 @ se3.rot_z(np.radians(0.5 * yaw_change))
    T_apex[:3, 3] = apex
    legs = [
        # grasp-lift, transport (up and over, then down in front of the target)
        Leg(at(T_O1, np.array([0.0, 0.0, lift]), 0.0, p["lift_tilt_deg"]), 1.0, 0.25),
        Leg(T_apex, 1.1, 0.0, overlap_s=0.1),
        Leg(at(T_O2, pre, p["yaw_err_deg"]), 1.1, p["hesitate_s"], overlap_s=0.1),
    ]
    if p.get("correction"):  # overshoots sideways, comes back
        legs.append(Leg(at(T_O2, pre + np.array([0.0, 0.0, -0.005]) + 0.02 * np.cross(
            [0.0, 0.0, 1.0], d), 0.5 * p["yaw_err_deg"]), 0.6, 0.2))
    legs += [
        # align: move in right above the target (clear of the neighbours), then lower it
        # vertically and release just above its place
        Leg(at(T_O2, np.array([*p["residual_xy_m"], above]), p["residual_yaw_deg"]), 1.0,
            0.35, fine=True),
        Leg(at(T_O2, np.array([*p["residual_xy_m"], RELEASE_DROP_M]), p["residual_yaw_deg"]),
            1.5, 0.35, fine=True),
    ]
    T_rest = T_O2 @ se3.rot_z(np.radians(p["residual_yaw_deg"]))
    T_rest[:3, 3] = T_O2[:3, 3] + np.array([*p["residual_xy_m"], 0.0])
    k = p["time_scale"]
    legs = [Leg(lg.T_target, lg.duration_s * k, lg.pause_s * k, lg.fine, lg.overlap_s * k)
            for lg in legs]
    take = perform(T_O1, legs, T_rest, style, p["hold_before_s"], p["hold_after_s"])
    task = {"O1": T_O1, "O2": T_O2, "reference": T_ref, "kind": "brick"}
    return take, task


def tile_demo(p: dict, style: Style) -> tuple[Take, dict]:
    """A ceiling tile from a stand up through a 1 x 1 T-bar frame onto its flanges."""
    l, b, h = TILE_SIZE_M
    spec = CeilingFrameSpec()
    T_wF = se3.trans(*p["frame_xyz"]) @ se3.rot_z(np.radians(p["frame_yaw_deg"]))
    T_O2 = seat_poses(spec, 1, 1, T_wF, TILE_SIZE_M)[0]
    T_O1 = se3.trans(*p["stand_xyz"]) @ se3.rot_z(np.radians(p["stand_yaw_deg"]))
    psi, th = np.radians(p["yaw_deg"]), np.radians(p["tilt_deg"])
    R_tilt = (se3.rot_z(psi) @ se3.rot_x(th))[:3, :3]
    u, n = R_tilt[:, 1], R_tilt[:, 2]  # tile +y (slides up along it), tile normal
    z_mid = spec.flange_thickness_m / 2.0
    half_extent_z = (b / 2.0) * u[2] + (h / 2.0) * abs(n[2])
    web_top = spec.flange_thickness_m + spec.web_height_m
    # the slot (where the tilted plane cuts the grid) sits slot_offset_m back from the centre
    # along the slide's horizontal direction, midway in the room the flanges and webs leave
    u_h = np.array([u[0], u[1], 0.0]) / np.hypot(u[0], u[1])
    lateral = np.array([*p["lateral_err_m"], 0.0]) - p.get("slot_offset_m", 0.0) * u_h
    s_a = (-TILE_BELOW_CLEAR_M - half_extent_z - z_mid) / u[2]
    s_b = (web_top + TILE_ABOVE_WEB_CLEAR_M + half_extent_z - z_mid) / u[2]
    line0 = np.array([0.0, 0.0, z_mid]) + lateral

    def F(R: Array, pos: Array) -> Array:
        return T_wF @ se3.make_T(R, pos)

    T_pre = F(R_tilt, line0 + s_a * u)
    T_mid = F(R_tilt, line0 + (s_a + 0.55 * (s_b - s_a)) * u)
    T_through = F(R_tilt, line0 + s_b * u)
    # Level: rotate about the trailing (lowest, -y) bottom edge, which stays above the webs.
    edge_point = line0 + s_b * u - (b / 2.0) * u - (h / 2.0) * n
    T_level = T_wF @ rot_about_line(edge_point, R_tilt[:, 0], -th) @ se3.make_T(
        R_tilt, line0 + s_b * u)
    z_hover = web_top + TILE_HOVER_CLEAR_M + h / 2.0
    res = np.array([*p["residual_xy_m"], 0.0])
    yaw_res = np.radians(p["residual_yaw_deg"])
    R_res = se3.rot_z(yaw_res)[:3, :3]
    T_back = F(se3.rot_z(np.radians(p["yawback_err_deg"]))[:3, :3],
               np.array([*p["yawback_err_m"], z_hover]))
    T_align = F(R_res, res + np.array([0.0, 0.0, web_top + 0.004 + h / 2.0]))
    z_seat = spec.flange_thickness_m + h / 2.0
    T_low = F(R_res, res + np.array([0.0, 0.0, z_seat + RELEASE_DROP_M]))
    T_below = T_wF @ se3.make_T(se3.rot_z(psi)[:3, :3] @ se3.rot_x(np.radians(
        p["transport_tilt_deg"]))[:3, :3], line0 + s_a * u + np.array([*p["below_offset_m"],
                                                                         -p["below_drop_m"]]))
    T_lift = T_O1 @ se3.trans(0.0, 0.0, p["lift_m"])
    legs = [
        Leg(T_lift, 0.9, 0.2),
        Leg(T_below, 1.6, 0.0, overlap_s=0.2),
        Leg(T_pre, 1.2, p["hesitate_s"], overlap_s=0.1),
        Leg(T_mid, 1.1 * p["slide_slowness"], p.get("mid_pause_s", 0.0)),
    ]
    if p.get("correction"):
        back = F(R_tilt, line0 + (s_a + 0.45 * (s_b - s_a)) * u)
        legs.append(Leg(back, 0.5, 0.15))
    legs += [
        Leg(T_through, 1.0 * p["slide_slowness"], 0.3),
        Leg(T_level, 1.4, 0.25),
        Leg(T_back, 1.3, 0.3),
        Leg(T_align, 0.9, 0.4, fine=True),
        Leg(T_low, 1.6, 0.3, fine=True),
    ]
    T_rest = F(R_res, res + np.array([0.0, 0.0, z_seat]))
    take = perform(T_O1, legs, T_rest, style, p["hold_before_s"], p["hold_after_s"])
    task = {"O1": T_O1, "O2": T_O2, "reference": T_wF, "kind": "ceiling_frame",
            "frame": spec.to_dict()}
    return take, task


# ----------------------------------------------------------------------------- writers
def _to_source(take: Take, frame: str, length_scale_m: float, rng: np.random.Generator,
               flip_prob: float) -> tuple[Array, Array]:
    """Canonical poses -> source-frame positions (source units) and quaternions ``wxyz``."""
    C = axis_map_matrix(frame)
    p = convert_positions(take.T_world_obj[:, :3, 3], C.T, 1.0 / length_scale_m)
    q = convert_quat_wxyz(se3.quat_wxyz_from_R(take.T_world_obj[:, :3, :3]), C.T)
    flip = rng.random(len(q)) < flip_prob
    q[flip] *= -1.0
    return p, q


def _g7(v: float) -> str:
    """Unity's float formatting (7 significant digits, ``E`` exponent)."""
    s = f"{v:.7G}"
    return "0" if s in ("-0", "0") else s


#: Start of the synthetic takes (UTC): fixed so the files are reproducible.
TAKE_START_UTC = dt.datetime(2026, 3, 14, 10, 0, 0, tzinfo=dt.UTC)
DOTNET_EPOCH = dt.datetime(1, 1, 1, tzinfo=dt.UTC)


def write_unity_log(take: Take, style: Style, rng: np.random.Generator, minutes: int) -> bytes:
    """Unity / Quest PoseCollector.cs log: 16 fields, .NET ticks, cut at a 4096-byte boundary
    (the logger's buffer was never flushed, like the real Quest logs)."""
    p, q = _to_source(take, "unity", 1.0, rng, style.flip_prob)
    start = TAKE_START_UTC + dt.timedelta(minutes=minutes)
    start_ticks = (start - DOTNET_EPOCH) // dt.timedelta(microseconds=1) * 10
    ticks = start_ticks + np.round(take.t_s * 1e7).astype(np.int64)
    out = io.StringIO()
    for k in range(len(ticks)):
        utc = int(ticks[k])
        local = utc + 36_000_000_000 + int(rng.integers(15, 40))  # UTC+1, a few ticks later
        when = DOTNET_EPOCH + dt.timedelta(microseconds=(local // 10)) + dt.timedelta(hours=0)
        out.write(f"{local},{utc},{when.year},{when.month},{when.day},{when.hour},"
                  f"{when.minute},{when.second},{when.microsecond // 1000},"
                  f"{_g7(p[k, 0])},{_g7(p[k, 1])},{_g7(p[k, 2])},"
                  f"{_g7(q[k, 1])},{_g7(q[k, 2])},{_g7(q[k, 3])},{_g7(q[k, 0])}\n")
    data = out.getvalue().encode()
    return data[: len(data) // 4096 * 4096]


def write_unreal_csv(take: Take, style: Style, rng: np.random.Generator, rotator: bool) -> bytes:
    """Unreal CSV export: Frame, Time [s], LocX/Y/Z [cm], Pitch/Yaw/Roll [deg] or QuatX..W."""
    p, q = _to_source(take, "unreal", 0.01, rng, 0.0 if rotator else style.flip_prob)
    t = 37.52 + take.t_s  # GetWorld()->GetTimeSeconds() since the level started
    frame0 = 4211
    out = io.StringIO()
    if rotator:
        pitch, yaw, roll = quat_wxyz_to_unreal_rotator(q)
        out.write("Frame,Time,LocX,LocY,LocZ,Pitch,Yaw,Roll\n")
        for k in range(len(t)):
            out.write(f"{frame0 + int(round(take.t_s[k] * style.rate_hz))},{t[k]:.5f},"
                      f"{p[k, 0]:.4f},{p[k, 1]:.4f},{p[k, 2]:.4f},"
                      f"{pitch[k]:.5f},{yaw[k]:.5f},{roll[k]:.5f}\n")
    else:
        out.write("Frame,Time,LocX,LocY,LocZ,QuatX,QuatY,QuatZ,QuatW\n")
        for k in range(len(t)):
            out.write(f"{frame0 + int(round(take.t_s[k] * style.rate_hz))},{t[k]:.5f},"
                      f"{p[k, 0]:.4f},{p[k, 1]:.4f},{p[k, 2]:.4f},"
                      f"{q[k, 1]:.7f},{q[k, 2]:.7f},{q[k, 3]:.7f},{q[k, 0]:.7f}\n")
    return out.getvalue().encode()


def write_csv_mm_yup(take: Take, style: Style, rng: np.random.Generator) -> bytes:
    """Generic CSV from a mocap-style exporter: ms, mm, right-handed Y up, scalar first."""
    p, q = _to_source(take, "rh_y_up", 0.001, rng, style.flip_prob)
    out = io.StringIO()
    out.write("# exported by a motion-capture style tool: time [ms], position [mm], Y up\n")
    out.write("time_ms,pos_x_mm,pos_y_mm,pos_z_mm,rot_w,rot_x,rot_y,rot_z\n")
    for k in range(len(p)):
        out.write(f"{take.t_s[k] * 1e3:.3f},{p[k, 0]:.3f},{p[k, 1]:.3f},{p[k, 2]:.3f},"
                  f"{q[k, 0]:.8f},{q[k, 1]:.8f},{q[k, 2]:.8f},{q[k, 3]:.8f}\n")
    return out.getvalue().encode()


def write_csv_plain(take: Take, style: Style, rng: np.random.Generator) -> bytes:
    """Headerless CSV ``t, x, y, z, qx, qy, qz, qw`` (s, m, Z up), like the KU Leuven logs."""
    p, q = _to_source(take, "rh_z_up", 1.0, rng, style.flip_prob)
    out = io.StringIO()
    for k in range(len(p)):
        out.write(f"{take.t_s[k]:.6f},{p[k, 0]:.7f},{p[k, 1]:.7f},{p[k, 2]:.7f},"
                  f"{q[k, 1]:.9f},{q[k, 2]:.9f},{q[k, 3]:.9f},{q[k, 0]:.9f}\n")
    return out.getvalue().encode()


def write_tum(take: Take, style: Style, rng: np.random.Generator) -> bytes:
    """TUM trajectory ``timestamp tx ty tz qx qy qz qw`` (Unix seconds, m, Z up)."""
    p, q = _to_source(take, "rh_z_up", 1.0, rng, style.flip_prob)
    t0 = (TAKE_START_UTC - dt.datetime(1970, 1, 1, tzinfo=dt.UTC)).total_seconds() + 1800.0
    out = io.StringIO()
    out.write("# timestamp tx ty tz qx qy qz qw\n")
    for k in range(len(p)):
        out.write(f"{t0 + take.t_s[k]:.6f} {p[k, 0]:.7f} {p[k, 1]:.7f} {p[k, 2]:.7f} "
                  f"{q[k, 1]:.9f} {q[k, 2]:.9f} {q[k, 3]:.9f} {q[k, 0]:.9f}\n")
    return out.getvalue().encode()


def write_mcap_ros2(take: Take, style: Style, rng: np.random.Generator, topic: str) -> bytes:
    """MCAP with ROS 2 ``geometry_msgs/msg/PoseStamped`` (CDR) on ``topic``; log time = stamp +
    a few ms of transport latency."""
    from mcap.writer import CompressionType, Writer

    from stages.ingest.readers.ros2_cdr import (
        POSE_STAMPED_NAME,
        POSE_STAMPED_SCHEMA,
        encode_pose_stamped,
    )

    p, q = _to_source(take, "rh_z_up", 1.0, rng, style.flip_prob)
    t0_ns = int((TAKE_START_UTC - dt.datetime(1970, 1, 1, tzinfo=dt.UTC)).total_seconds()
                * 1e9) + 3_600_000_000_000
    buf = io.BytesIO()
    w = Writer(buf, compression=CompressionType.NONE)
    w.start(profile="ros2", library="virtual_demonstrator")
    sid = w.register_schema(POSE_STAMPED_NAME, "ros2msg", POSE_STAMPED_SCHEMA.encode())
    cid = w.register_channel(topic, "cdr", sid)
    latency = rng.integers(2_000_000, 5_000_000, len(p))
    for k in range(len(p)):
        stamp = t0_ns + int(round(take.t_s[k] * 1e9))
        data = encode_pose_stamped(stamp // 1_000_000_000, stamp % 1_000_000_000, "world",
                                   tuple(p[k]), (q[k, 1], q[k, 2], q[k, 3], q[k, 0]))
        w.add_message(cid, log_time=stamp + int(latency[k]), data=data,
                      publish_time=stamp + int(latency[k]), sequence=k)
    w.finish()
    return buf.getvalue()


# ----------------------------------------------------------------------------- sidecars
def _fmt_list(v: Array | tuple[float, ...], nd: int) -> str:
    return "[" + ", ".join(f"{float(x):.{nd}f}" for x in np.asarray(v).ravel()) + "]"


def _pose_toml(T: Array) -> str:
    q = se3.quat_wxyz_from_R(T[:3, :3])
    return f"position_m = {_fmt_list(T[:3, 3], 6)}\nquat_wxyz = {_fmt_list(q, 9)}\n"


def sidecar_toml(spec: DemoSpec, task: dict, source: str, size: tuple[float, ...],
                 take: Take) -> str:
    """The recording.toml of a generated demonstration."""
    s = spec.style
    lines = [
        "# Synthetic recording made by recordings/virtual_demonstrator.py (not a real VR take).",
        "format_version = 1",
        f'name = "{spec.name}"',
        f'description = "{spec.description}"',
        "synthetic = true",
        f'task_kind = "{spec.kind}"',
        f"object_size_m = {_fmt_list(size, 4)}",
        "",
        "[source]",
        source.rstrip(),
        "",
        "# Task instance, canonical world frame (right-handed, Z up, metres).",
        "[task.O1]",
        _pose_toml(task["O1"]).rstrip(),
        "",
        "[task.O2]",
        _pose_toml(task["O2"]).rstrip(),
        "",
        "[task.reference]",
        f'kind = "{task["kind"]}"',
        _pose_toml(task["reference"]).rstrip(),
    ]
    if "frame" in task:
        lines += ["", "# The ceiling frame the demo was made for (CeilingFrameSpec fields).",
                  "[task.frame]"]
        lines += [f"{k} = {v:g}" for k, v in task["frame"].items()]
        lines += ["grid = [1, 1]", "cell = [0, 0]"]
    lines += ["", "# How the virtual demonstrator made it (documentation only).", "[generator]",
              'script = "recordings/virtual_demonstrator.py"', f"seed = {s.seed}",
              f"rate_hz = {s.rate_hz:g}", f"speed = {s.speed:g}",
              f"tremor_peak_mm = {s.tremor_mm:g}", f"noise_mm = {s.noise_mm:g}",
              f"duration_s = {take.t_s[-1]:.3f}", f"samples = {len(take.t_s)}"]
    return "\n".join(lines) + "\n"


SOURCES: dict[str, tuple[str, str]] = {
    "unity_log": ("object_pose.txt",
                  'file = "object_pose.txt"\nformat = "unity_log"\nframe = "unity"\n'
                  'length_unit = "m"\ntime_unit = "ticks"\n'),
    "unreal_rotator": ("BrickTake.csv",
                       'file = "BrickTake.csv"\nformat = "unreal_csv"\nframe = "unreal"\n'
                       'length_unit = "cm"\nrotation = "rotator"\n'),
    "unreal_quat": ("TileTake.csv",
                    'file = "TileTake.csv"\nformat = "unreal_csv"\nframe = "unreal"\n'
                    'length_unit = "cm"\nrotation = "quaternion"\n'),
    "csv_mm_yup": ("poses.csv",
                   'file = "poses.csv"\nformat = "csv"\nframe = "rh_y_up"\nlength_unit = "mm"\n'
                   'time_unit = "ms"\nheader = true\n\n[source.columns]\nt = "time_ms"\n'
                   'x = "pos_x_mm"\ny = "pos_y_mm"\nz = "pos_z_mm"\nqw = "rot_w"\nqx = "rot_x"\n'
                   'qy = "rot_y"\nqz = "rot_z"\n'),
    "csv_plain": ("poses.csv",
                  'file = "poses.csv"\nformat = "csv"\nframe = "rh_z_up"\nlength_unit = "m"\n'
                  'time_unit = "s"\nheader = false\nquaternion_order = "xyzw"\n'),
    "tum": ("trajectory.txt",
            'file = "trajectory.txt"\nformat = "tum"\nframe = "rh_z_up"\nlength_unit = "m"\n'),
    "mcap_ros2": ("tile_pose.mcap",
                  'file = "tile_pose.mcap"\nformat = "mcap"\nframe = "rh_z_up"\n'
                  'topic = "/vr/tile_pose"\n'),
}


def _writer(name: str) -> Callable[[Take, Style, np.random.Generator], bytes]:
    return {
        "unity_log": lambda t, s, r: write_unity_log(t, s, r, minutes=s.seed % 50),
        "unreal_rotator": lambda t, s, r: write_unreal_csv(t, s, r, rotator=True),
        "unreal_quat": lambda t, s, r: write_unreal_csv(t, s, r, rotator=False),
        "csv_mm_yup": write_csv_mm_yup,
        "csv_plain": write_csv_plain,
        "tum": write_tum,
        "mcap_ros2": lambda t, s, r: write_mcap_ros2(t, s, r, "/vr/tile_pose"),
    }[name]


# ----------------------------------------------------------------------------- the demos
_BRICK_COMMON = dict(time_scale=1.35, lift_m=0.10, apex_m=0.14, approach_back_m=0.06,
                     above_m=0.09, pre_rise_m=0.015,
                     hold_before_s=0.6, hold_after_s=1.4, hesitate_s=0.4, lift_tilt_deg=0.0)
_TILE_COMMON = dict(frame_xyz=(0.42, 0.0, 0.78), frame_yaw_deg=0.0, lift_m=0.10,
                    hold_before_s=0.6, hold_after_s=1.6, hesitate_s=0.5, slide_slowness=1.0,
                    transport_tilt_deg=25.0, below_drop_m=0.10, slot_offset_m=0.017,
                    below_offset_m=(0.0, 0.0),
                    yawback_err_m=(0.004, -0.003), yawback_err_deg=2.0)
_L, _B, _H = BRICK_SIZE_M

DEMOS: tuple[DemoSpec, ...] = (
    DemoSpec("brick_demo_1", "brick", Style(seed=101, rate_hz=72, speed=0.9, tremor_mm=0.7,
                                             flip_prob=0.02),
             "unity_log", "Brick from the pile placed beside a reference brick (wall along x); "
             "Quest 2 log at 72 Hz.",
             dict(_BRICK_COMMON, pile_xy=(0.42, -0.36), pile_yaw_deg=0.0,
                  ref_xyz=(0.45, 0.12, _H / 2), wall_yaw_deg=0.0,
                  offset_in_ref=(_L + BRICK_GAP_M, 0.0, 0.0), approach_deg=0.0,
                  yaw_err_deg=4.0, residual_xy_m=(0.0012, -0.0008), residual_yaw_deg=0.4,
                  correction=True)),
    DemoSpec("brick_demo_2", "brick", Style(seed=202, rate_hz=90, speed=1.15, tremor_mm=0.9),
             "unreal_rotator", "Brick turned 90 degrees and placed beside a reference brick "
             "(wall along y); Unreal CSV with rotators at 90 Hz.",
             dict(_BRICK_COMMON, pile_xy=(0.38, -0.40), pile_yaw_deg=15.0,
                  ref_xyz=(0.55, -0.02, _H / 2), wall_yaw_deg=90.0,
                  offset_in_ref=(_L + BRICK_GAP_M, 0.0, 0.0), approach_deg=60.0,
                  apex_m=0.17, yaw_err_deg=-6.0, residual_xy_m=(-0.0015, 0.0010),
                  residual_yaw_deg=-0.6, hesitate_s=0.7)),
    DemoSpec("brick_demo_3", "brick", Style(seed=303, rate_hz=90, speed=0.8, tremor_mm=0.6,
                                             repeat_prob=0.02, flip_prob=0.03),
             "csv_mm_yup", "Brick placed on top of a first-course brick with a half-brick "
             "offset; generic CSV in mm and ms, Y up, at 90 Hz.",
             dict(_BRICK_COMMON, pile_xy=(0.45, -0.32), pile_yaw_deg=-10.0,
                  ref_xyz=(0.50, 0.15, _H / 2), wall_yaw_deg=0.0,
                  offset_in_ref=((_L + BRICK_GAP_M) / 2, 0.0, _H + COURSE_GAP_M),
                  approach_deg=-30.0, apex_m=0.26, above_m=0.085, lift_tilt_deg=3.0,
                  yaw_err_deg=3.0,
                  residual_xy_m=(0.0007, 0.0011), residual_yaw_deg=0.3, correction=True)),
    DemoSpec("brick_demo_4", "brick", Style(seed=404, rate_hz=72, speed=1.0, tremor_mm=1.0,
                                             flip_prob=0.02),
             "tum", "Brick placed beside a second-course brick (on top of the first course); "
             "TUM trajectory at 72 Hz.",
             dict(_BRICK_COMMON, pile_xy=(0.36, -0.30), pile_yaw_deg=5.0,
                  ref_xyz=(0.48, 0.05, _H * 1.5 + COURSE_GAP_M), wall_yaw_deg=20.0,
                  offset_in_ref=(_L + BRICK_GAP_M, 0.0, 0.0), approach_deg=100.0,
                  yaw_err_deg=-3.0, residual_xy_m=(-0.0006, -0.0012), residual_yaw_deg=-0.2,
                  hold_after_s=1.0)),
    DemoSpec("tile_demo_1", "tile", Style(seed=505, rate_hz=72, speed=0.9, tremor_mm=0.6,
                                           flip_prob=0.02),
             "unity_log", "Ceiling tile lifted, yawed 45 deg, tilted 40 deg and pushed up "
             "through a 1 x 1 T-bar frame, levelled above the webs, lowered onto the flanges; "
             "Quest 2 log at 72 Hz.",
             dict(_TILE_COMMON, stand_xyz=(0.36, -0.32, 0.30), stand_yaw_deg=0.0,
                  yaw_deg=45.0, tilt_deg=40.0, lateral_err_m=(0.003, -0.002),
                  residual_xy_m=(0.0004, -0.0003), residual_yaw_deg=0.05, correction=True)),
    DemoSpec("tile_demo_2", "tile", Style(seed=606, rate_hz=90, speed=1.1, tremor_mm=0.8),
             "mcap_ros2", "Ceiling tile, steeper tilt (43 deg), yaw 44 deg, approached from the "
             "robot's left; MCAP with ROS 2 PoseStamped at 90 Hz.",
             dict(_TILE_COMMON, stand_xyz=(0.30, 0.34, 0.32), stand_yaw_deg=10.0,
                  yaw_deg=44.0, tilt_deg=43.0, lateral_err_m=(-0.004, 0.002),
                  residual_xy_m=(-0.0003, 0.0002), residual_yaw_deg=-0.04,
                  below_offset_m=(-0.05, 0.03), hesitate_s=0.8, yawback_err_deg=-2.5)),
    DemoSpec("tile_demo_3", "tile", Style(seed=707, rate_hz=90, speed=0.85, tremor_mm=0.5,
                                           flip_prob=0.03),
             "unreal_quat", "Ceiling tile, shallower tilt (37 deg), yaw 46 deg, slow careful "
             "slide with a pause mid-way; Unreal CSV with quaternions at 90 Hz.",
             dict(_TILE_COMMON, stand_xyz=(0.44, -0.30, 0.28), stand_yaw_deg=-5.0,
                  yaw_deg=46.0, tilt_deg=37.0, lateral_err_m=(0.0, 0.004),
                  residual_xy_m=(0.0002, 0.0004), residual_yaw_deg=0.06, slide_slowness=1.4,
                  mid_pause_s=0.5)),
    DemoSpec("tile_demo_4", "tile", Style(seed=808, rate_hz=72, speed=1.2, tremor_mm=0.9,
                                           repeat_prob=0.015, flip_prob=0.02),
             "csv_plain", "Ceiling tile, quick confident demonstration (tilt 41 deg, yaw 45 "
             "deg) under a frame turned 15 deg; headerless CSV at 72 Hz.",
             dict(_TILE_COMMON, frame_xyz=(0.45, 0.05, 0.80), frame_yaw_deg=15.0,
                  stand_xyz=(0.34, -0.30, 0.30), stand_yaw_deg=15.0, yaw_deg=45.0,
                  tilt_deg=41.0, lateral_err_m=(0.002, 0.002), residual_xy_m=(-0.0004, 0.0),
                  residual_yaw_deg=0.03, correction=True, hesitate_s=0.3)),
)


def generate(spec: DemoSpec) -> dict[str, bytes]:
    """The files of one recording folder: ``{file name: bytes}``."""
    make = brick_demo if spec.kind == "brick" else tile_demo
    take, task = make(spec.params, spec.style)
    rng = np.random.default_rng(spec.style.seed + 1)
    file_name, source = SOURCES[spec.writer]
    size = BRICK_SIZE_M if spec.kind == "brick" else TILE_SIZE_M
    return {
        file_name: _writer(spec.writer)(take, spec.style, rng),
        "recording.toml": sidecar_toml(spec, task, source, size, take).encode(),
    }


# ----------------------------------------------------------------------------- comparison
_NUMBER = re.compile(r"[-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?")
#: Decoded MCAP pose values agree within this (absolute, m or quaternion units).
MCAP_VALUE_TOL = 1e-12
#: Decoded MCAP log / header times agree within this many nanoseconds.
MCAP_TIME_TOL_NS = 2


def _last_digit_unit(token: str) -> float:
    """Value of one unit in the last printed digit of a number token.

    >>> _last_digit_unit("1.2345"), _last_digit_unit("12"), _last_digit_unit("1.5E-05")
    (0.0001, 1.0, 1e-06)
    """
    mant, _, exp = token.lower().partition("e")
    decimals = len(mant.split(".")[1]) if "." in mant else 0
    return 10.0 ** (int(exp or 0) - decimals)


def compare_text(a: bytes, b: bytes, max_report: int = 3) -> list[str]:
    """Differences between two text exports beyond their printed precision.

    Everything but numbers must match exactly; two numbers agree when they differ by at most
    one unit of the last printed digit (a float that differs in its last bit may round the
    other way when printed). A cut-off last line (the Unity logs end mid-row) is compared on
    the part both files have.
    """
    la, lb = a.decode().split("\n"), b.decode().split("\n")
    if len(la) != len(lb):
        return [f"{len(la)} lines vs {len(lb)}"]
    out: list[str] = []
    for k, (x, y) in enumerate(zip(la, lb, strict=True)):
        if x == y:
            continue
        last = k == len(la) - 1
        if last:
            n = min(len(x), len(y))
            x, y = x[:n], y[:n]
        tx, ty = _NUMBER.split(x), _NUMBER.split(y)
        nx, ny = _NUMBER.findall(x), _NUMBER.findall(y)
        if last:  # the cut may fall inside a number: drop the partial last token
            nx, ny, tx, ty = nx[:-1], ny[:-1], tx[:-1], ty[:-1]
        if tx != ty or len(nx) != len(ny):
            out.append(f"line {k + 1}: text differs: {x[:60]!r} vs {y[:60]!r}")
        else:
            for u, v in zip(nx, ny, strict=True):
                tol = 1.01 * max(_last_digit_unit(u), _last_digit_unit(v))
                if abs(float(u) - float(v)) > tol:
                    out.append(f"line {k + 1}: {u} vs {v} (tolerance {tol:g})")
                    break
        if len(out) >= max_report:
            break
    return out


def _mcap_messages(data: bytes) -> list[tuple[str, int, int, int, str, tuple, tuple]]:
    from mcap.reader import make_reader

    from stages.ingest.readers.ros2_cdr import decode_pose_stamped

    rows = []
    for _schema, channel, msg in make_reader(io.BytesIO(data)).iter_messages():
        sec, nsec, frame, pos, quat = decode_pose_stamped(msg.data)
        rows.append((channel.topic, msg.log_time, msg.sequence, sec * 1_000_000_000 + nsec,
                     frame, tuple(pos), tuple(quat)))
    return rows


def compare_mcap(a: bytes, b: bytes, max_report: int = 3) -> list[str]:
    """Differences between two PoseStamped MCAP recordings beyond :data:`MCAP_VALUE_TOL`."""
    ra, rb = _mcap_messages(a), _mcap_messages(b)
    if len(ra) != len(rb):
        return [f"{len(ra)} messages vs {len(rb)}"]
    out: list[str] = []
    for k, (x, y) in enumerate(zip(ra, rb, strict=True)):
        if (x[0], x[2], x[4]) != (y[0], y[2], y[4]):
            out.append(f"message {k}: topic / sequence / frame differ")
        elif max(abs(x[1] - y[1]), abs(x[3] - y[3])) > MCAP_TIME_TOL_NS:
            out.append(f"message {k}: times differ by more than {MCAP_TIME_TOL_NS} ns")
        elif max(abs(u - v) for u, v in zip(x[5] + x[6], y[5] + y[6], strict=True)) \
                > MCAP_VALUE_TOL:
            out.append(f"message {k}: pose differs by more than {MCAP_VALUE_TOL:g}")
        if len(out) >= max_report:
            break
    return out


def compare_files(file_name: str, a: bytes, b: bytes) -> list[str]:
    """Differences between a bundled file and a regenerated one, by decoded value (empty: the
    same recording). Byte-identity is a property of re-runs on one machine only."""
    if a == b:
        return []
    if file_name.endswith(".mcap"):
        return compare_mcap(a, b)
    return compare_text(a, b)


def main(argv: list[str] | None = None) -> int:
    """Write (or with ``--check`` compare) every bundled recording folder."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=HERE, help="folder to write into")
    ap.add_argument("--check", action="store_true", help="compare with the files on disk")
    ap.add_argument("names", nargs="*", help="only these recordings")
    args = ap.parse_args(argv)
    bad = 0
    for spec in DEMOS:
        if args.names and spec.name not in args.names:
            continue
        folder = args.out / spec.name
        for fname, data in generate(spec).items():
            path = folder / fname
            if args.check:
                if not path.is_file():
                    bad += 1
                    print(f"MISSING {path}")
                    continue
                diffs = compare_files(fname, path.read_bytes(), data)
                bad += bool(diffs)
                same = "same bytes" if path.read_bytes() == data else "same values"
                print(f"DIFFERENT {path}: {diffs[0]}" if diffs else f"{same} {path}")
            else:
                folder.mkdir(parents=True, exist_ok=True)
                path.write_bytes(data)
                print(f"wrote {path} ({len(data)} bytes)")
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
