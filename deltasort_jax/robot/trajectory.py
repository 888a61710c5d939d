"""Joint-space trajectories of planned moves: the paper's InverseTrajectory and
OutputTrajectory (Algorithm 1, lines 12-13).

A pick or place move is the engine's bow path (:func:`deltasort_jax.model.motion.bow_point`)
travelled with the engine's modified trapezoidal law
(:func:`deltasort_jax.model.motion.modified_trapezoid_profile`); nothing of the physics is
written again here. Composing them with the inverse kinematics gives
``theta(t) = IK(bow_point(s(t)))``; joint speeds and accelerations are its exact first
and second time derivatives, by nested forward-mode differentiation (``jax.jvp``) --
no finite differences.

Moves come from an event log (``docs/formats.md#event-log``, :func:`moves_from_events`) or
straight from simulator outputs (:func:`beat_moves`, used by the batched report over
random beats). Times are those of the log: seconds from the run's start (from the
beat's start in single mode).

Per move:

* pick: from the previous point (the previous place point of the run, or
  ``start_xy_mm`` where the robot starts) at ``t_start_s`` to the pick point at
  ``t_pick_s`` (where the moving item is met);
* place: from the pick point at ``t_pick_s + pick_dwell_s`` to the slot at ``t_place_s``.

Dwells are not sampled (the robot stands still).
"""

from __future__ import annotations

import functools
from pathlib import Path
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import pandas as pd

from ..engine.policies import check_policy, standalone_policies
from ..engine.simulate import simulate_beat
from ..files import atomic_write_csv, read_input_csv
from ..model.layouts import random_beats
from ..model.motion import (
    bow_path_length,
    bow_point,
    bow_segments,
    effective_corner_radius,
    modified_trapezoid_duration,
    modified_trapezoid_profile,
)
from ..model.scene import Params, Scene, make_params
from ..runtime.parallel import batch_apply
from .kinematics import Kin, ik, ik_margin, make_kin

MOVE_KINDS = ("pick", "place")
TRAJECTORY_COLUMNS = (
    "beat", "slot", "item", "move", "t_s", "x_mm", "y_mm", "z_mm",
    "theta1_rad", "theta2_rad", "theta3_rad",
    "omega1_rad_s", "omega2_rad_s", "omega3_rad_s",
    "alpha1_rad_s2", "alpha2_rad_s2", "alpha3_rad_s2",
)
REQUIRED_EVENT_COLUMNS = (
    "beat", "slot", "item", "status", "t_start_s", "t_pick_s", "pick_x_mm", "pick_y_mm",
    "t_place_s", "place_x_mm", "place_y_mm",
)
MODES = ("single", "continuous")
EVENT_STATUSES = ("picked", "missed")  # the status column of docs/formats.md#event-log
# an event log's move duration must match the motion law to this (float32 logs of long
# continuous runs carry ~1e-4 s of rounding; a wrong start point costs >= ~10 ms)
DURATION_TOL_S = 2e-3
# examples per compiled chunk, one fixed width each: an event log of any length
# reuses one program (per n_points for the peaks)
SAMPLE_CHUNK = 8192  # samples of the dense sampler
PEAK_CHUNK = 256  # moves of the peak report
_INSIDE = 1e-5  # fraction of a segment's duration by which its end samples stay inside it


def default_dtype():
    """float64 when JAX runs with x64 enabled, else float32."""
    return np.float64 if jax.config.jax_enable_x64 else np.float32


def motion_params(scene: Scene, dtype: Any = None) -> Params:
    """Traced motion-law parameters of ``scene`` (h, R, v_max, a_max, dwells, ...)."""
    return make_params(scene, dtype=default_dtype() if dtype is None else dtype)


# ---------------------------------------------------------------------------------
# one sample of one move
# ---------------------------------------------------------------------------------
class JointSample(NamedTuple):
    """State of the robot at one time of a move.

    Fields:
        p: (3,) plate centre, mm.
        theta: (3,) joint angles, rad.
        omega: (3,) joint speeds d theta / dt, rad/s.
        alpha: (3,) joint accelerations d^2 theta / dt^2, rad/s^2.
        reachable: () bool, the IK exists at p.
        margin: () smallest IK margin of the three arms (< 0 unreachable).
    """

    p: Any
    theta: Any
    omega: Any
    alpha: Any
    reachable: Any
    margin: Any


def move_duration_s(path_mm, params: Params):
    """Duration of a move of bow length ``path_mm`` (the engine's motion law)."""
    return modified_trapezoid_duration(path_mm, params.v_max_mm_s, params.a_max_mm_s2)


def joint_sample(t_rel, start_xy, end_xy, params: Params, work_z_mm, kin: Kin) -> JointSample:
    """Joint state at time ``t_rel`` (s since the move's start) of one bow move.

    ``theta(t) = IK(bow_point(s(t)))``; ``omega`` and ``alpha`` are its exact time
    derivatives (nested ``jax.jvp`` through the motion law, the bow geometry and the
    IK). Pure, vmappable over every argument.

    Args:
        t_rel: () time since the move's start, s (clipped to [0, duration]).
        start_xy, end_xy: (2,) start and end of the move in the working plane, mm.
        params: :class:`Params` (h, R, v_max, a_max).
        work_z_mm: () height of the working plane, mm.
        kin: :class:`Kin`.
    """
    d = jnp.sqrt(jnp.sum((end_xy - start_xy) ** 2))
    path = bow_path_length(d, params.h_mm, params.corner_radius_mm)
    one = jnp.ones_like(t_rel)

    def theta_of_t(t):
        s = modified_trapezoid_profile(t, path, params.v_max_mm_s, params.a_max_mm_s2)[0]
        p = bow_point(s, start_xy, end_xy, work_z_mm, params.h_mm, params.corner_radius_mm)
        theta, ok = ik(p, kin)
        return theta, (p, ok)

    def theta_and_omega(t):
        theta, omega, aux = jax.jvp(theta_of_t, (t,), (one,), has_aux=True)
        return (theta, omega), aux

    (theta, omega), (_, alpha), (p, ok) = jax.jvp(theta_and_omega, (t_rel,), (one,), has_aux=True)
    return JointSample(p, theta, omega, alpha, ok, jnp.min(ik_margin(p, kin)))


# ---------------------------------------------------------------------------------
# per-move peaks on a fixed number of samples (batched report)
# ---------------------------------------------------------------------------------
class MovePeaks(NamedTuple):
    """Peaks of one move over its samples.

    Fields:
        duration_s: () move duration.
        speed: (3,) max |omega_i|, rad/s.
        accel: (3,) max |alpha_i|, rad/s^2.
        theta_min, theta_max: (3,) joint angle range, rad.
        reachable: () bool, every sample reachable.
        margin: () smallest IK margin over the samples.
    """

    duration_s: Any
    speed: Any
    accel: Any
    theta_min: Any
    theta_max: Any
    reachable: Any
    margin: Any


def time_at_arclength(s_target, path_mm, params: Params, iterations: int = 48):
    """Time since the move's start at which the motion law reaches arc length
    ``s_target`` (bisection on the monotone ``s(t)``; 48 halvings of ~0.3 s reach
    float64 resolution). Pure, vmappable."""
    duration = move_duration_s(path_mm, params)

    def body(_, bounds):
        lo, hi = bounds
        mid = 0.5 * (lo + hi)
        below = modified_trapezoid_profile(mid, path_mm, params.v_max_mm_s, params.a_max_mm_s2)[0] < s_target
        return jnp.where(below, mid, lo), jnp.where(below, hi, mid)

    lo, hi = jax.lax.fori_loop(0, iterations, body, (jnp.zeros_like(duration), duration))
    return 0.5 * (lo + hi)


def segment_times(start_xy, end_xy, params: Params):
    """Times (6,) at which a bow move enters its five segments (up, corner arc,
    across, corner arc, down) and ends, s since the move's start, and the move's
    effective corner radius (mm).

    The segments are those of :func:`deltasort_jax.model.motion.bow_point`
    (:func:`deltasort_jax.model.motion.bow_segments`).
    """
    d = jnp.sqrt(jnp.sum((end_xy - start_xy) ** 2))
    path = bow_path_length(d, params.h_mm, params.corner_radius_mm)
    r = effective_corner_radius(d, params.h_mm, params.corner_radius_mm)
    breaks = jnp.stack(bow_segments(d, params.h_mm, params.corner_radius_mm))
    inner = jax.vmap(lambda s: time_at_arclength(s, path, params))(breaks)
    zero = jnp.zeros_like(d)
    return jnp.concatenate([zero[None], inner, move_duration_s(path, params)[None]]), r


def move_peaks(start_xy, end_xy, params: Params, work_z_mm, kin: Kin, n_points: int = 64) -> MovePeaks:
    """Peak joint speed and acceleration of one move. Pure; vmap over moves.

    The move is sampled on ``5 * max(2, n_points // 5)`` times: the same number in
    each of its five segments (uniform in time, from just after the segment's start to
    just before its end), so the short corner arcs, where the centripetal
    acceleration ``v^2 / R`` peaks, are always sampled. A move with a sharp corner (effective corner radius 0: ``R = 0`` or
    ``d = 0``) changes direction at non-zero speed; its acceleration is unbounded and
    reported as ``inf``.
    """
    k = max(2, n_points // 5)
    tb, r_eff = segment_times(start_xy, end_xy, params)
    # the acceleration jumps where an arc begins or ends (the curvature does): sample
    # each segment just inside its ends, so both one-sided values are seen, whatever
    # side of the jump the rounding of a boundary time would fall on
    frac = jnp.linspace(_INSIDE, 1.0 - _INSIDE, k, dtype=tb.dtype)
    t = (tb[:-1, None] + (tb[1:] - tb[:-1])[:, None] * frac[None, :]).reshape(-1)
    js = jax.vmap(lambda tt: joint_sample(tt, start_xy, end_xy, params, work_z_mm, kin))(t)
    accel = jnp.max(jnp.abs(js.alpha), axis=0)
    return MovePeaks(
        duration_s=tb[-1],
        speed=jnp.max(jnp.abs(js.omega), axis=0),
        accel=jnp.where(r_eff > 0, accel, jnp.inf),
        theta_min=jnp.min(js.theta, axis=0),
        theta_max=jnp.max(js.theta, axis=0),
        reachable=jnp.all(js.reachable),
        margin=jnp.min(js.margin),
    )


def beat_moves(events, start_xy):
    """The 2N moves of one simulated beat (simulator outputs, jnp).

    Args:
        events: :class:`deltasort_jax.engine.simulate.SlotEvents` of one beat, fields (N,)
            or (N, 2); empty slots hold ``item = -1`` and NaN.
        start_xy: (2,) where the robot is at the beat's start.
    Returns:
        start (2N, 2), end (2N, 2), valid (2N,) bool; moves ordered pick 0, place 0,
        pick 1, place 1, ...
    """
    filled = events.item >= 0
    n = filled.shape[0]
    idx = jnp.arange(n)
    # the last filled slot before each slot (-1: none): the robot is at its place point
    last = jax.lax.cummax(jnp.where(filled, idx, -1))
    prev = jnp.concatenate([jnp.array([-1]), last[:-1]])
    place = jnp.where(filled[:, None], events.place_xy, 0.0)
    pick = jnp.where(filled[:, None], events.pick_xy, 0.0)
    start = jnp.where((prev >= 0)[:, None], place[jnp.maximum(prev, 0)], jnp.asarray(start_xy, place.dtype))
    starts = jnp.stack([start, pick], axis=1).reshape(2 * n, 2)
    ends = jnp.stack([pick, place], axis=1).reshape(2 * n, 2)
    valid = jnp.repeat(filled, 2)
    return starts, ends, valid


def _peaks_of_moves(starts, ends, valid, params, work_z_mm, kin, n_points):
    """:func:`move_peaks` of the (M,) moves ``starts -> ends``; moves that did not happen
    (``valid`` False) have zero peaks and count as reachable."""
    pk = jax.vmap(lambda a, b: move_peaks(a, b, params, work_z_mm, kin, n_points))(starts, ends)
    zero = lambda x: jnp.where(valid.reshape((-1,) + (1,) * (x.ndim - 1)), x, jnp.zeros_like(x))
    return pk._replace(
        duration_s=zero(pk.duration_s), speed=zero(pk.speed), accel=zero(pk.accel),
        reachable=pk.reachable | ~valid, margin=jnp.where(valid, pk.margin, jnp.inf),
    )


@functools.cache
def _beat_report_fn(policy: str, n_points: int):
    """Per-beat function for :func:`deltasort_jax.runtime.parallel.batch_apply`: simulate a
    single beat, then the peaks of its 2N moves."""

    def fn(items_xy, params, work_z_mm, kin):
        res = simulate_beat(items_xy, params, policy, wait=False)
        starts, ends, valid = beat_moves(res.events, params.start_xy_mm)
        return _peaks_of_moves(starts, ends, valid, params, work_z_mm, kin, n_points), valid

    return fn


@functools.cache
def move_peaks_fn(n_points: int):
    """Per-move :func:`move_peaks` with a static ``n_points`` (one object per value, for
    :func:`deltasort_jax.runtime.parallel.batch_apply`)."""
    return functools.partial(move_peaks, n_points=n_points)


# ---------------------------------------------------------------------------------
# event logs -> moves
# ---------------------------------------------------------------------------------
class Moves(NamedTuple):
    """The moves of an event log (NumPy, M moves, in time order).

    Fields:
        beat, slot, item: (M,) int.
        kind: (M,) int, 0 pick, 1 place (:data:`MOVE_KINDS`).
        t0_s: (M,) start time of the move on the log's clock, s.
        start_xy, end_xy: (M, 2) mm.
        duration_s: (M,) duration from the motion law, s.
    """

    beat: np.ndarray
    slot: np.ndarray
    item: np.ndarray
    kind: np.ndarray
    t0_s: np.ndarray
    start_xy: np.ndarray
    end_xy: np.ndarray
    duration_s: np.ndarray


def read_events_csv(path: str | Path) -> pd.DataFrame:
    """Read an event log; ``ValueError`` if missing or without the needed columns."""
    df = read_input_csv(path, "events", REQUIRED_EVENT_COLUMNS)
    return df


def _check_indices(index, beat_slot_item: np.ndarray, n_slots: int) -> None:
    """Beat, slot and item of every picked row are integers >= 0, the slot < ``n_slots``.

    Args:
        index: (M,) the rows' labels in the log (named in the error).
        beat_slot_item: (M, 3) the rows' beat, slot and item fields.
        n_slots: items_per_beat of the scene.
    """
    for col, name in enumerate(("beat", "slot", "item")):
        v = beat_slot_item[:, col]
        hi = n_slots if name == "slot" else np.inf
        bad = (v < 0) | (v >= hi) | (v != np.floor(v))
        if bad.any():
            i = int(np.argmax(bad))
            allowed = f"in [0, {n_slots}) (items_per_beat of the scene)" if name == "slot" else ">= 0"
            raise ValueError(f"events row {index[i]}, column {name}: must be an integer {allowed}, got {v[i]:g}")


def moves_from_events(df: pd.DataFrame, scene: Scene, mode: str = "single") -> Moves:
    """Turn the ``picked`` rows of an event log into moves, checked against the scene.

    The pick move of a row starts at the previous row's place point in the same
    beat; the first row of a beat starts at ``start_xy_mm`` (``mode="single"``: every
    beat starts there) or at the previous beat's last place point
    (``mode="continuous"``; beat 0 starts at ``start_xy_mm``).

    Raises:
        ValueError: unknown mode, non-numeric or non-finite fields, times out of order,
            or a move whose logged duration differs from the scene's motion law by more
            than :data:`DURATION_TOL_S` (wrong ``--scene`` or ``--mode``), naming the row.
    """
    if mode not in MODES:
        raise ValueError(f"mode must be one of {MODES}, got {mode!r}")
    if "status" in df.columns:
        status = df["status"].astype(str)
        unknown = ~status.isin(EVENT_STATUSES).to_numpy()
        if unknown.any():
            i = int(np.argmax(unknown))
            raise ValueError(f"events row {df.index[i]}, column status: must be one of {EVENT_STATUSES}, "
                             f"got {df['status'].iloc[i]!r}")
        rows = df[status == "picked"]
    else:
        rows = df
    cols = ["beat", "slot", "item", "t_start_s", "t_pick_s", "pick_x_mm", "pick_y_mm",
            "t_place_s", "place_x_mm", "place_y_mm"]
    try:
        num = rows[cols].apply(pd.to_numeric, errors="raise").to_numpy(dtype=np.float64)
    except (ValueError, TypeError) as exc:
        raise ValueError(f"events: non-numeric value in the picked rows ({exc})") from exc
    if len(num) == 0:
        raise ValueError("events: no picked rows (nothing to sample)")
    bad = ~np.all(np.isfinite(num), axis=1)
    if bad.any():
        i = int(np.argmax(bad))
        raise ValueError(f"events: picked row {rows.index[i]} has an empty or non-finite field")
    _check_indices(rows.index, num[:, :3], scene.items_per_beat)
    beat, slot, item, t_start, t_pick, px, py, t_place, qx, qy = num.T
    pick = np.stack([px, py], axis=1)
    place = np.stack([qx, qy], axis=1)
    # time order within each beat, beats in order of first appearance
    first = pd.Series(beat).map({b: i for i, b in enumerate(dict.fromkeys(beat))}).to_numpy()
    order = np.lexsort((t_start, first))
    beat, slot, item, t_start, t_pick, t_place = (a[order] for a in (beat, slot, item, t_start, t_pick, t_place))
    pick, place = pick[order], place[order]
    index = rows.index.to_numpy()[order]
    new_beat = np.r_[True, beat[1:] != beat[:-1]]
    prev = np.roll(place, 1, axis=0)
    start_xy = np.asarray(scene.start_xy_mm, dtype=np.float64)
    if mode == "single":
        prev[new_beat] = start_xy
    else:
        prev[0] = start_xy
    m = len(beat)
    params = make_params(scene, dtype=np.float64)
    d1 = np.hypot(*(pick - prev).T)
    d2 = np.hypot(*(place - pick).T)
    dur1 = np.asarray(jax.device_get(_durations(d1, params)), dtype=np.float64)
    dur2 = np.asarray(jax.device_get(_durations(d2, params)), dtype=np.float64)
    log1 = t_pick - t_start
    log2 = t_place - t_pick - scene.pick_dwell_s
    for name, log, dur in (("pick", log1, dur1), ("place", log2, dur2)):
        err = np.abs(log - dur)
        if np.any(err > DURATION_TOL_S):
            i = int(np.argmax(err > DURATION_TOL_S))
            raise ValueError(
                f"events row {index[i]} (beat {int(beat[i])}, slot {int(slot[i])}): the {name} move "
                f"lasts {log[i]:.6f} s in the log but {dur[i]:.6f} s by the scene's motion law "
                f"(from {np.round(prev[i] if name == 'pick' else pick[i], 3).tolist()} to "
                f"{np.round(pick[i] if name == 'pick' else place[i], 3).tolist()} mm); "
                f"is --scene the log's scene and --mode its mode ({mode} assumed)?"
            )
    inter = lambda a, b: np.stack([a, b], axis=1).reshape((2 * m,) + a.shape[1:])
    return Moves(
        beat=inter(beat, beat).astype(np.int64),
        slot=inter(slot, slot).astype(np.int64),
        item=inter(item, item).astype(np.int64),
        kind=np.tile([0, 1], m),
        t0_s=inter(t_start, t_pick + scene.pick_dwell_s),
        start_xy=inter(prev, pick),
        end_xy=inter(pick, place),
        duration_s=inter(dur1, dur2),
    )


@jax.jit
def _durations(d, params):
    return move_duration_s(bow_path_length(d, params.h_mm, params.corner_radius_mm), params)


# ---------------------------------------------------------------------------------
# dense sampling -> trajectory table (OutputTrajectory)
# ---------------------------------------------------------------------------------
def joint_samples(t_rel, start_xy, end_xy, params: Params, work_z_mm, kin: Kin) -> JointSample:
    """:func:`joint_sample` of B samples, each of its own move (NumPy outputs).

    Evaluated in chunks of :data:`SAMPLE_CHUNK` samples (the last one padded): one
    compiled program for any B.

    Args:
        t_rel: (B,) time since each sample's move started, s.
        start_xy, end_xy: (B, 2) each sample's move, mm.
        params, work_z_mm, kin: as :func:`joint_sample` (shared by every sample).
    """
    return batch_apply(joint_sample, (t_rel, start_xy, end_xy), (params, work_z_mm, kin),
                       chunk_size=SAMPLE_CHUNK, min_chunk=SAMPLE_CHUNK)


def sample_moves(moves: Moves, scene: Scene, dt_s: float = 0.001) -> pd.DataFrame:
    """Sample every move every ``dt_s`` (and at its end) -> the trajectory table.

    Returns:
        DataFrame with :data:`TRAJECTORY_COLUMNS` (``docs/formats.md#joint-trajectories``), one row
        per sample, moves in time order.
    Raises:
        ValueError: bad ``dt_s``, or a sample outside the workspace of the robot
            (naming the move and the point) -- never a NaN in the table.
    """
    if not (np.isfinite(dt_s) and 1e-6 <= dt_s <= 1.0):
        raise ValueError(f"dt must be in [1e-6, 1] s, got {dt_s}")
    n_per = np.floor(moves.duration_s / dt_s + 1e-9).astype(np.int64) + 1  # 0, dt, ..., < T
    has_end = moves.duration_s - (n_per - 1) * dt_s > 1e-9 * max(dt_s, 1.0)
    counts = n_per + has_end
    total = int(counts.sum())
    if total > 50_000_000:
        raise ValueError(f"dt = {dt_s} s gives {total} samples (> 5e7); use a larger --dt")
    move_idx = np.repeat(np.arange(len(counts)), counts)
    offs = np.arange(total) - np.repeat(np.cumsum(counts) - counts, counts)
    t_rel = np.minimum(offs * dt_s, moves.duration_s[move_idx])
    dtype = default_dtype()
    params = motion_params(scene, dtype)
    kin = make_kin(scene, dtype)
    z0 = np.asarray(scene.work_z_mm, dtype)
    js = joint_samples(t_rel.astype(dtype), moves.start_xy.astype(dtype)[move_idx],
                       moves.end_xy.astype(dtype)[move_idx], params, z0, kin)
    bad = ~js.reachable | ~np.all(np.isfinite(js.theta) & np.isfinite(js.omega) & np.isfinite(js.alpha), axis=1)
    if bad.any():
        i = int(np.argmax(bad))
        m = move_idx[i]
        raise ValueError(
            f"beat {moves.beat[m]}, slot {moves.slot[m]}, {MOVE_KINDS[moves.kind[m]]} move: the point "
            f"{np.round(js.p[i], 3).tolist()} mm at t = {moves.t0_s[m] + t_rel[i]:.6f} s is outside the "
            f"Delta robot's workspace (IK margin {js.margin[i]:.3g}); see `deltasort workspace`"
        )
    out = {
        "beat": moves.beat[move_idx],
        "slot": moves.slot[move_idx],
        "item": moves.item[move_idx],
        "move": np.asarray(MOVE_KINDS)[moves.kind[move_idx]],
        "t_s": moves.t0_s[move_idx] + t_rel,
        "x_mm": js.p[:, 0], "y_mm": js.p[:, 1], "z_mm": js.p[:, 2],
    }
    for name, arr in (("theta", js.theta), ("omega", js.omega), ("alpha", js.alpha)):
        unit = {"theta": "rad", "omega": "rad_s", "alpha": "rad_s2"}[name]
        for j in range(3):
            out[f"{name}{j + 1}_{unit}"] = arr[:, j].astype(np.float64)
    return pd.DataFrame(out, columns=list(TRAJECTORY_COLUMNS))


def write_trajectory_csv(path: str | Path, df: pd.DataFrame) -> None:
    atomic_write_csv(path, df, float_format="%.10g")


# ---------------------------------------------------------------------------------
# limit reports
# ---------------------------------------------------------------------------------
def check_limits(scene: Scene) -> tuple[float, float]:
    """The scene's joint limits, validated (> 0)."""
    v, a = scene.max_joint_speed_rad_s, scene.max_joint_accel_rad_s2
    if not (np.isfinite(v) and v > 0):
        raise ValueError(f"max_joint_speed_rad_s must be a finite number > 0, got {v}")
    if not (np.isfinite(a) and a > 0):
        raise ValueError(f"max_joint_accel_rad_s2 must be a finite number > 0, got {a}")
    return float(v), float(a)


def _check_points(n_points: int) -> None:
    if not (isinstance(n_points, int) and 2 <= n_points <= 4096):
        raise ValueError(f"points must be an integer in [2, 4096], got {n_points}")


def events_peaks(moves: Moves, scene: Scene, n_points: int = 64) -> MovePeaks:
    """Per-move peaks (NumPy, leading axis M) of the moves of an event log.

    Evaluated in equal chunks of :data:`PEAK_CHUNK` moves (the last one padded), so
    every log compiles the same program once per ``n_points``.
    """
    _check_points(n_points)
    dtype = default_dtype()
    params, kin = motion_params(scene, dtype), make_kin(scene, dtype)
    z0 = np.asarray(scene.work_z_mm, dtype)
    return batch_apply(move_peaks_fn(n_points), (moves.start_xy.astype(dtype), moves.end_xy.astype(dtype)),
                       (params, z0, kin), chunk_size=PEAK_CHUNK, min_chunk=PEAK_CHUNK, devices=1)


def random_beats_peaks(scene: Scene, n_beats: int, policy: str = "greedy", order: str = "bottom_to_top",
                       belt_speed_mm_s: float | None = None, seed: int = 0, n_points: int = 64,
                       chunk_size: int = 32):
    """Simulate ``n_beats`` random single beats and the peaks of all their moves.

    One jitted program per chunk of beats (simulate, then vmap over the 2N moves and
    the ``n_points`` samples of each), sharded over the JAX devices
    (:func:`deltasort_jax.runtime.parallel.batch_apply`).

    Returns:
        (peaks, valid, meta): :class:`MovePeaks` with leading axes (K, 2N), the (K, 2N)
        mask of moves that happened, and the arrays beat (K, 2N), slot, kind.
    """
    check_policy(policy, standalone_policies())
    _check_points(n_points)
    if not (isinstance(n_beats, int) and n_beats >= 1):
        raise ValueError(f"beats must be an integer >= 1, got {n_beats}")
    dtype = default_dtype()
    params = make_params(scene, order, belt_speed_mm_s, dtype=dtype)
    kin = make_kin(scene, dtype)
    layouts = np.asarray(random_beats(jax.random.PRNGKey(seed), scene, n_beats, dtype=dtype))
    fn = _beat_report_fn(policy, n_points)
    peaks, valid = batch_apply(fn, (layouts,), (params, np.asarray(scene.work_z_mm, dtype), kin),
                               chunk_size=chunk_size)
    n2 = valid.shape[1]
    meta = {
        "beat": np.repeat(np.arange(n_beats), n2).reshape(n_beats, n2),
        "slot": np.tile(np.repeat(np.arange(n2 // 2), 2), (n_beats, 1)),
        "kind": np.tile([0, 1], (n_beats, n2 // 2)),
    }
    return peaks, valid, meta


def _stats(x: np.ndarray) -> dict[str, float]:
    if x.size == 0:
        return {}
    return {"min": float(x.min()), "mean": float(x.mean()), "p50": float(np.percentile(x, 50)),
            "p95": float(np.percentile(x, 95)),
            "p99": float(np.percentile(x, 99)), "max": float(x.max())}


def limit_report(peaks: MovePeaks, valid, beat, slot, kind, scene: Scene, top: int = 10):
    """Summarise per-move peaks against the scene's joint limits.

    Args:
        peaks: :class:`MovePeaks` (NumPy), any leading shape; valid/beat/slot/kind alike.
    Returns:
        (report dict, flagged DataFrame): the DataFrame lists every move over a limit
        or unreachable (columns beat, slot, move, duration_s, peak_speed_rad_s,
        peak_accel_rad_s2, over_speed, over_accel, reachable).
    """
    vlim, alim = check_limits(scene)
    valid = np.asarray(valid, bool)
    lead = valid.ndim
    flat = lambda x: np.asarray(x).reshape((valid.size,) + np.asarray(x).shape[lead:])
    valid = valid.ravel()
    speed = flat(peaks.speed)[valid]
    accel = flat(peaks.accel)[valid]
    reach = flat(peaks.reachable)[valid]
    dur = flat(peaks.duration_s)[valid]
    b, s, k = flat(beat)[valid], flat(slot)[valid], flat(kind)[valid]
    vmax, amax = speed.max(axis=1), accel.max(axis=1)
    over_v, over_a = vmax > vlim, amax > alim
    flagged = over_v | over_a | ~reach
    table = pd.DataFrame({
        "beat": b, "slot": s, "move": np.asarray(MOVE_KINDS)[k], "duration_s": dur,
        "peak_speed_rad_s": vmax, "peak_accel_rad_s2": amax,
        "over_speed": over_v, "over_accel": over_a, "reachable": reach,
    })
    worst = np.argsort(-np.maximum(vmax / vlim, amax / alim))[:top]
    report = {
        "moves": int(valid.sum()),
        "limits": {"max_joint_speed_rad_s": vlim, "max_joint_accel_rad_s2": alim},
        "peak_joint_speed_rad_s": [float(v) for v in speed.max(axis=0)],
        "peak_joint_accel_rad_s2": [float(a) for a in accel.max(axis=0)],
        "per_move_peak_speed_rad_s": _stats(vmax),
        "per_move_peak_accel_rad_s2": _stats(amax),
        "per_move_peak_by_kind": {
            name: {"speed_rad_s_max": float(vmax[k == i].max()) if (k == i).any() else None,
                   "accel_rad_s2_max": float(amax[k == i].max()) if (k == i).any() else None}
            for i, name in enumerate(MOVE_KINDS)
        },
        "moves_over_speed_limit": int(over_v.sum()),
        "moves_over_accel_limit": int(over_a.sum()),
        "moves_unreachable": int((~reach).sum()),
        "moves_flagged": int(flagged.sum()),
        "flagged_fraction": float(flagged.mean()),
        "worst_moves": table.iloc[worst].to_dict(orient="records"),
    }
    return report, table[flagged].reset_index(drop=True)
