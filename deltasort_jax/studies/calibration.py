"""Search the paper's open scene parameters for the scene closest to Tables 2 and 3.

The paper leaves open (``docs/model.md#open-parameters``): a_max, the corner radius
R, the dwells, the start point O, the box (position, rows x cols, pitch, the two
numberings of Fig. 5) and where the belt and its item band lie. Every one of them is a traced
:class:`~deltasort_jax.model.scene.Params` field (the slots are a traced (N, 2) array), so
a batch of candidate scenes runs through the same two compiled single-beat programs
(FS and GRS) as one vmapped batch.

**Search space** (physically plausible bounds; the box is above the belt, in +y --
its mirror image in y is statistically the same scene):

==========================  =================================================
a_max                       2 g .. 15 g (log-uniform), g = 9806.65 mm/s^2
corner radius R             0 .. h (= 150 mm)
pick / place dwell          0 .. 0.1 s each
start point O               anywhere in the 800 x 800 mm workspace
belt (350 mm wide)          lower edge y in [-400, 50 - H] mm (H: box height)
item band margin            0 .. 50 mm from each belt edge
box grid rows x cols        3x20, 4x15, 5x12, 6x10, 10x6, 12x5, 15x4, 20x3
pitch x / y                 20 .. 80 mm (box at most 800 mm wide, 450 mm tall)
box position                inside the workspace, gap 0 .. (free space) above
                            the belt edge, any x
numbering (Fig. 5)          by rows (rows along x, stacked in y) or by columns
                            (progressing along x, the belt direction); order 1
                            from the belt side / far side (rows) or from the
                            downstream / upstream end (columns); raster or
                            serpentine; order 2 = order 1's lines reversed
==========================  =================================================

lambda stays at the scene's value (100): in single beats f of eq. 12 is 0 for
almost every decision (see :mod:`deltasort_jax.studies.lambda_search`).

**Objective**: weighted squared error over 12 numbers -- Table 2's mean beat time
(sigma 0.25 s, about the standard error of a 10-beat mean) and SD (sigma 0.15 s) of
FS1, GRS1, FS2, GRS2 at 7 mm/s, and Table 3's change of the mean beat time from 6
to 8.5 mm/s (sigma 0.05 s) -- all on the same random beats for every candidate
(common random numbers). **Search**: uniform random candidates (the default scene
included), then cross-entropy refinement (a diagonal Gaussian fitted to the elite
in the normalised parameter cube, categorical choices resampled from the elite),
fixed seed. The robot's joint limits (scene ``max_joint_accel_rad_s2``,
``max_joint_speed_rad_s``) are a constraint: candidates whose GRS moves exceed them
(inverse kinematics along every bow of a beat, :func:`joint_peaks`) rank last.
Walking down the ranking, candidates whose GRS moves exceed the robot's joint speed or
acceleration limits (inverse kinematics along every bow, :func:`joint_check`) are
dropped; the first top-k within the limits and the default are re-scored on fresh,
larger samples.
**Reachability**: on a static belt the exact assignment optimum
(:func:`deltasort_jax.planners.assignment.static_optimum`) bounds every planner's gain
over FS.
"""

from __future__ import annotations

import dataclasses
import functools
import json
import math
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pandas as pd

from ..files import atomic_write_csv, atomic_write_text, json_text
from ..model.layouts import random_beats
from ..model.scene import ORDERS, Scene, load_scene, make_params
from ..planners.assignment import assign, static_costs
from ..robot.kinematics import check_points, make_kin
from ..robot.trajectory import move_peaks, random_beats_peaks
from ..runtime.evaluate import fs_beats, single_beats
from ..runtime.parallel import batch_apply
from ..runtime.progress import progress_bar
from .paper import PAPER_GAINS_PCT, paper_table
from .sizes import SIZES, profile_for

G_MM_S2 = 9806.65
GRIDS = ((3, 20), (4, 15), (5, 12), (6, 10), (10, 6), (12, 5), (15, 4), (20, 3))
MAJORS = ("rows", "columns")
FILLS = ("raster", "serpentine")
# continuous parameters, each from a unit coordinate u in [0, 1]
CONT = ("a_max", "radius", "pick_dwell", "place_dwell", "start_x", "start_y", "belt", "margin", "gap",
        "pitch_x", "pitch_y", "box_x")
BOUNDS_TEXT = {
    "a_max_mm_s2": "2 g .. 15 g (log-uniform)", "corner_radius_mm": "0 .. h", "pick_dwell_s": "0 .. 0.1 s",
    "place_dwell_s": "0 .. 0.1 s", "start_xy_mm": "workspace", "belt_lower_edge_mm": "-400 .. 50 - H",
    "item_margin_mm": "0 .. 50", "box_pitch_mm": "20 .. 80 (box <= 800 x 450 mm)",
    "box_gap_mm": "0 .. free space above the belt", "grid": "rows x cols = 60 (8 shapes)",
    "numbering": "rows / columns x from near/far (downstream/upstream) x raster/serpentine",
}
BELT_WIDTH_MM = 350.0
SPEEDS = (6.0, 7.0, 8.5)  # Table 3's ends and Table 2's speed
STRATS = ("FS1", "GRS1", "FS2", "GRS2")
SIGMA = {"mean": 0.25, "sd": 0.15, "delta": 0.05}
SUMMARY = "calibration_summary.json"  # written by run, rendered by deltasort_jax.report.calibration


def paper_targets():
    """Table 2 means / SDs at 7 mm/s and Table 3's 6 -> 8.5 mm/s change, per strategy."""
    t2 = paper_table(2).set_index("beat")
    t3 = paper_table(3)
    out = {}
    for s in STRATS:
        g = t3[t3["strategy"] == s].set_index("v_conveyor_mm_s")["mean_beat_time_s"]
        out[s] = {"mean": float(t2.loc["mean", f"BT_{s}_s"]), "sd": float(t2.loc["sd", f"BT_{s}_s"]),
                  "delta": float(g.loc[8.5] - g.loc[6.0])}
    return out


# ---------------------------------------------------------------------------------
# candidates: unit cube + categorical choices -> physical parameters -> Params
# ---------------------------------------------------------------------------------
@dataclasses.dataclass
class Candidates:
    """A batch of C candidate scenes.

    Attributes:
        u: (C, len(CONT)) unit coordinates of the continuous parameters.
        grid, major, flip, fill: (C,) int categorical choices (indices into GRIDS,
            MAJORS, {0: order 1 from the belt side / downstream, 1: from the far side
            / upstream}, FILLS).
    """

    u: np.ndarray
    grid: np.ndarray
    major: np.ndarray
    flip: np.ndarray
    fill: np.ndarray

    def __len__(self):
        return len(self.grid)

    def take(self, idx):
        return Candidates(self.u[idx], self.grid[idx], self.major[idx], self.flip[idx], self.fill[idx])

    @staticmethod
    def concat(parts):
        return Candidates(*(np.concatenate([getattr(p, f.name) for p in parts])
                            for f in dataclasses.fields(Candidates)))


def random_candidates(rng, n: int) -> Candidates:
    return Candidates(rng.random((n, len(CONT))), rng.integers(0, len(GRIDS), n),
                      rng.integers(0, 2, n), rng.integers(0, 2, n), rng.integers(0, 2, n))


def decode(c: Candidates, h_mm: float = 150.0) -> dict:
    """Physical parameters (each (C,) or (C, 2)) of the candidates, within the bounds."""
    u = {k: c.u[:, i] for i, k in enumerate(CONT)}
    rows = np.array([GRIDS[g][0] for g in c.grid], float)
    cols = np.array([GRIDS[g][1] for g in c.grid], float)
    a_max = np.exp(np.log(2 * G_MM_S2) + u["a_max"] * (np.log(15 * G_MM_S2) - np.log(2 * G_MM_S2)))
    px = 20.0 + u["pitch_x"] * (np.minimum(80.0, 800.0 / cols) - 20.0)
    py = 20.0 + u["pitch_y"] * (np.minimum(80.0, 450.0 / rows) - 20.0)
    box_w, box_h = cols * px, rows * py
    belt_lo = -400.0 + u["belt"] * (50.0 - box_h + 400.0)
    margin = 50.0 * u["margin"]
    gap = u["gap"] * (400.0 - (belt_lo + BELT_WIDTH_MM) - box_h)
    cy = belt_lo + BELT_WIDTH_MM + gap + box_h / 2
    cx = -400.0 + box_w / 2 + u["box_x"] * (800.0 - box_w)
    return {
        "a_max_mm_s2": a_max, "corner_radius_mm": h_mm * u["radius"],
        "pick_dwell_s": 0.1 * u["pick_dwell"], "place_dwell_s": 0.1 * u["place_dwell"],
        "start_xy_mm": np.stack([-400 + 800 * u["start_x"], -400 + 800 * u["start_y"]], 1),
        "belt_lower_edge_mm": belt_lo, "item_band_mm": np.stack([belt_lo + margin, belt_lo + BELT_WIDTH_MM - margin], 1),
        "box_center_xy_mm": np.stack([cx, cy], 1), "box_rows": rows.astype(int), "box_cols": cols.astype(int),
        "box_pitch_x_mm": px, "box_pitch_y_mm": py, "box_gap_mm": gap,
        "numbering": np.array([MAJORS[m] for m in c.major]), "flip": c.flip.copy(),
        "box_fill": np.array([FILLS[f] for f in c.fill]),
    }


def encode_scene(scene: Scene) -> Candidates:
    """The unit coordinates of a scene of the search space (the default ``paper`` one).

    Raises ``ValueError`` if the scene lies outside the space (explicit slots, a grid
    that is not listed, the box not above the belt, ...).
    """
    if scene.slots_override_mm:
        raise ValueError("scenes with explicit slots_mm are outside the search space")
    g = GRIDS.index((scene.box_rows, scene.box_cols)) if (scene.box_rows, scene.box_cols) in GRIDS else None
    if g is None:
        raise ValueError(f"grid {scene.box_rows} x {scene.box_cols} is not one of {GRIDS}")
    rows, cols = GRIDS[g]
    px, py = scene.box_pitch_x_mm, scene.box_pitch_y_mm
    box_w, box_h = cols * px, rows * py
    band_lo, band_hi = scene.belt_y_min_mm, scene.belt_y_max_mm
    margin = (BELT_WIDTH_MM - (band_hi - band_lo)) / 2
    belt_lo = band_lo - margin
    cx, cy = scene.box_center_xy_mm
    gap = (cy - box_h / 2) - (belt_lo + BELT_WIDTH_MM)
    lin = lambda v, lo, hi: (v - lo) / (hi - lo) if hi > lo else 0.0
    u = {
        "a_max": lin(math.log(scene.a_max_mm_s2), math.log(2 * G_MM_S2), math.log(15 * G_MM_S2)),
        "radius": scene.corner_radius_mm / scene.h_mm,
        "pick_dwell": scene.pick_dwell_s / 0.1, "place_dwell": scene.place_dwell_s / 0.1,
        "start_x": (scene.start_xy_mm[0] + 400) / 800, "start_y": (scene.start_xy_mm[1] + 400) / 800,
        "belt": lin(belt_lo, -400.0, 50.0 - box_h), "margin": margin / 50.0,
        "gap": lin(gap, 0.0, 400.0 - (belt_lo + BELT_WIDTH_MM) - box_h),
        "pitch_x": lin(px, 20.0, min(80.0, 800.0 / cols)), "pitch_y": lin(py, 20.0, min(80.0, 450.0 / rows)),
        "box_x": lin(cx, -400 + box_w / 2, 400 - box_w / 2),
    }
    vec = np.array([[u[k] for k in CONT]])
    if np.any(vec < -1e-9) or np.any(vec > 1 + 1e-9):
        bad = CONT[int(np.argmax((vec < -1e-9) | (vec > 1 + 1e-9)))]
        raise ValueError(f"scene parameter {bad!r} lies outside the search space")
    return Candidates(np.clip(vec, 0, 1), np.array([g]), np.array([0]), np.array([0]),
                      np.array([FILLS.index(scene.box_fill)]))


@functools.cache
def slot_pattern(rows: int, cols: int, major: str, flip: int, fill: str, order: str) -> np.ndarray:
    """(60, 2) slot offsets in pitch units from the box centre, in fill order.

    ``rows``: lines are the rows (along x, stacked in y; the box is above the belt, so
    row 0 is the one nearest the belt); ``columns``: lines are the columns (along y,
    side by side in x; column 0 is the most downstream, smallest x). Order 1
    (``bottom_to_top``) starts at line 0, or at the last line if ``flip``; order 2
    (``top_to_bottom``) visits the lines in reverse. Within a line slots go in +x
    (rows) or +y (columns), alternating line by line for ``serpentine``. With
    ``rows``, ``flip = 0`` this is :func:`deltasort_jax.model.scene.box_slots`.
    """
    xs = np.arange(cols) - (cols - 1) / 2.0
    ys = np.arange(rows) - (rows - 1) / 2.0
    lines, along = (ys, xs) if major == "rows" else (xs, ys)
    if flip:
        lines = lines[::-1]
    if order == "top_to_bottom":
        lines = lines[::-1]
    out = []
    for r, line in enumerate(lines):
        run = along[::-1] if (fill == "serpentine" and r % 2 == 1) else along
        out.extend(((a, line) if major == "rows" else (line, a)) for a in run)
    arr = np.asarray(out)
    arr.flags.writeable = False  # cached
    return arr


def candidate_slots(phys: dict, i: int, order: str) -> np.ndarray:
    """(60, 2) slot coordinates of candidate i, mm."""
    pat = slot_pattern(int(phys["box_rows"][i]), int(phys["box_cols"][i]), str(phys["numbering"][i]),
                       int(phys["flip"][i]), str(phys["box_fill"][i]), order)
    pitch = np.array([phys["box_pitch_x_mm"][i], phys["box_pitch_y_mm"][i]])
    return phys["box_center_xy_mm"][i] + pat * pitch


def candidate_scene(phys: dict, i: int, base: Scene, name: str = "paper_fit") -> Scene:
    """The :class:`Scene` of candidate i (validated); explicit ``slots_mm`` only where the
    numbering is not the scene's own box numbering (rows, flip 0)."""
    override = ()
    if not (phys["numbering"][i] == "rows" and int(phys["flip"][i]) == 0):
        override = tuple((o, tuple(map(tuple, candidate_slots(phys, i, o).tolist()))) for o in ORDERS)
    lo, hi = phys["item_band_mm"][i]
    return base.replace(
        name=name, a_max_mm_s2=float(phys["a_max_mm_s2"][i]),
        corner_radius_mm=float(phys["corner_radius_mm"][i]),
        pick_dwell_s=float(phys["pick_dwell_s"][i]), place_dwell_s=float(phys["place_dwell_s"][i]),
        start_xy_mm=tuple(float(v) for v in phys["start_xy_mm"][i]),
        belt_y_min_mm=float(lo), belt_y_max_mm=float(hi),
        box_center_xy_mm=tuple(float(v) for v in phys["box_center_xy_mm"][i]),
        box_rows=int(phys["box_rows"][i]), box_cols=int(phys["box_cols"][i]),
        box_pitch_x_mm=float(phys["box_pitch_x_mm"][i]), box_pitch_y_mm=float(phys["box_pitch_y_mm"][i]),
        box_fill=str(phys["box_fill"][i]), slots_override_mm=override,
    )


def candidate_params(phys: dict, order: str, speed: float, base: Scene, dtype):
    """Batched :class:`Params` (C,) of the candidates for one order and belt speed."""
    c = len(phys["a_max_mm_s2"])
    p = make_params(base, order, speed, dtype=dtype)
    slots = np.stack([candidate_slots(phys, i, order) for i in range(c)])
    rep = lambda x: np.broadcast_to(np.asarray(x), (c,) + np.shape(x)).astype(dtype)
    return p._replace(
        belt_speed_mm_s=rep(p.belt_speed_mm_s), lam=rep(p.lam),
        a_max_mm_s2=phys["a_max_mm_s2"].astype(dtype), v_max_mm_s=rep(p.v_max_mm_s), h_mm=rep(p.h_mm),
        corner_radius_mm=phys["corner_radius_mm"].astype(dtype),
        pick_dwell_s=phys["pick_dwell_s"].astype(dtype), place_dwell_s=phys["place_dwell_s"].astype(dtype),
        x_min_mm=rep(p.x_min_mm), x_max_mm=rep(p.x_max_mm), f_unit_mm=rep(p.f_unit_mm),
        f_offset=rep(p.f_offset), start_xy_mm=phys["start_xy_mm"].astype(dtype), slots_mm=slots.astype(dtype),
    )


def candidate_layouts(unit_layout, phys: dict, scene: Scene):
    """(C, K, N, 2): the same beats for every candidate, y mapped into its item band.

    ``unit_layout`` is drawn by :func:`deltasort_jax.model.layouts.random_beats` for ``scene``
    (x is the same in every scene; y is rescaled from ``scene``'s band).
    """
    lay = np.asarray(unit_layout)
    uy = (lay[..., 1] - scene.belt_y_min_mm) / (scene.belt_y_max_mm - scene.belt_y_min_mm)
    lo, hi = phys["item_band_mm"][:, 0], phys["item_band_mm"][:, 1]
    y = lo[:, None, None] + (hi - lo)[:, None, None] * uy[None]
    x = np.broadcast_to(lay[..., 0], y.shape)
    return np.stack([x, y], -1)


# ---------------------------------------------------------------------------------
# scoring
# ---------------------------------------------------------------------------------
def simulate_candidates(cands: Candidates, unit_layout, base: Scene, speeds=SPEEDS, progress=None,
                        return_picks: bool = False):
    """Beat times (C, strategies, speeds, K) of FS and GRS for both orders (and, with
    ``return_picks``, GRS's pick points (C, orders, N, 2) in the first beat at the
    middle speed, for :func:`joint_peaks`)."""
    dtype = np.float64 if jax.config.jax_enable_x64 else np.float32
    phys = decode(cands, base.h_mm)
    lay = candidate_layouts(unit_layout, phys, base).astype(dtype)  # (C, K, N, 2)
    c, k = lay.shape[:2]
    out = np.zeros((c, len(STRATS), len(speeds), k))
    picks = np.zeros((c, len(ORDERS)) + lay.shape[2:])
    for oi, order in enumerate(ORDERS):
        for vi, v in enumerate(speeds):
            p = candidate_params(phys, order, v, base, dtype)
            pk = jax.tree_util.tree_map(lambda x: np.repeat(x, k, axis=0), p)
            flat = lay.reshape(c * k, *lay.shape[2:])
            out[:, 2 * oi, vi] = fs_beats(flat, pk, progress).beat_time_s.reshape(c, k)
            gr = single_beats(flat, pk, "greedy", progress=progress)
            out[:, 2 * oi + 1, vi] = gr.beat_time_s.reshape(c, k)
            if vi == len(speeds) // 2:
                picks[:, oi] = gr.pick_xy.reshape(c, k, *lay.shape[2:])[:, 0]
    return (out, picks) if return_picks else out


JOINT_PENALTY = 1.0e4  # added to the score of a candidate beyond the joint limits
JOINT_CHUNK = 2048  # moves per compiled chunk of the joint-peak program (one fixed width)
JOINT_POINTS = 16  # samples per move (3 per bow segment)


def _joint_peak(start_xy, end_xy, params, work_z_mm, kin):
    """Peak joint acceleration (rad/s^2), speed (rad/s) and reachability of one move."""
    pk = move_peaks(start_xy, end_xy, params, work_z_mm, kin, JOINT_POINTS)
    return jnp.max(pk.accel), jnp.max(pk.speed), pk.reachable


def joint_peaks(cands: Candidates, picks, base: Scene, speed: float = 7.0):
    """Peak joint acceleration (rad/s^2) and speed (rad/s) of GRS's moves per candidate.

    The 2N moves of one beat per order (O -> pick 1 -> slot 1 -> pick 2 -> ...), each
    sampled by :func:`deltasort_jax.robot.trajectory.move_peaks` (inverse kinematics along
    the bow with exact derivatives) with the candidate's motion law; one compiled
    program for every candidate.

    Args:
        picks: (C, orders, N, 2) pick points from :func:`simulate_candidates`.
    Returns:
        accel (C,), speed (C,), reachable (C,) bool.
    """
    c = len(cands)
    dtype = np.float64 if jax.config.jax_enable_x64 else np.float32
    phys = decode(cands, base.h_mm)
    starts, ends, plist = [], [], []
    for oi, order in enumerate(ORDERS):
        p = candidate_params(phys, order, speed, base, dtype)
        slots = np.asarray(p.slots_mm)
        prev = np.concatenate([np.asarray(p.start_xy_mm)[:, None], slots[:, :-1]], axis=1)
        pk = np.asarray(picks[:, oi], dtype)
        starts.append(np.stack([prev, pk], 2).reshape(c, -1, 2))  # pick move, place move, ...
        ends.append(np.stack([pk, slots], 2).reshape(c, -1, 2))
        plist.append(p)
    m = starts[0].shape[1]  # moves per beat
    n_ord = len(ORDERS)
    a = np.concatenate(starts, 1).reshape(-1, 2)  # (C * orders * m, 2), candidate-major
    b = np.concatenate(ends, 1).reshape(-1, 2)
    cand_of = np.repeat(np.arange(c), n_ord * m)
    order_of = np.tile(np.repeat(np.arange(n_ord), m), c)
    stacked = jax.tree_util.tree_map(lambda *xs: np.stack(xs), *plist)  # (orders, C, ...)
    params = jax.tree_util.tree_map(lambda x: np.asarray(x)[order_of, cand_of], stacked)
    ok = np.all(np.isfinite(a), 1) & np.all(np.isfinite(b), 1)  # an empty slot has NaN picks
    a, b = np.where(ok[:, None], a, 0.0).astype(dtype), np.where(ok[:, None], b, 1.0).astype(dtype)
    kin = make_kin(base, dtype)
    z = np.asarray(base.work_z_mm, dtype)
    acc, spd, reach = batch_apply(_joint_peak, (a, b, params), (z, kin), chunk_size=JOINT_CHUNK,
                                  fast_compile=True, min_chunk=JOINT_CHUNK, devices=1)
    per = lambda x: x.reshape(c, n_ord * m)
    return (per(np.where(ok, acc, 0.0)).max(1), per(np.where(ok, spd, 0.0)).max(1),
            per(reach | ~ok).all(1))


def stats_of(bt, speeds=SPEEDS):
    """Model statistics per candidate: dict strategy -> mean / sd at 7 mm/s, delta 6 -> 8.5."""
    i7, i6, i85 = speeds.index(7.0), speeds.index(6.0), speeds.index(8.5)
    out = {}
    for si, s in enumerate(STRATS):
        out[s] = {"mean": bt[:, si, i7].mean(-1), "sd": bt[:, si, i7].std(-1, ddof=1),
                  "delta": bt[:, si, i85].mean(-1) - bt[:, si, i6].mean(-1)}
    return out


def score_of(stats, targets=None):
    """Weighted squared error (C,) and residuals (C, 12) in units of sigma."""
    targets = targets or paper_targets()
    res = []
    for s in STRATS:
        for key in ("mean", "sd", "delta"):
            res.append((stats[s][key] - targets[s][key]) / SIGMA[key])
    res = np.stack(res, -1)
    return np.sum(res**2, -1), res


RESIDUAL_NAMES = [f"{s}_{k}" for s in STRATS for k in ("mean", "sd", "delta")]


def static_gain(cands: Candidates, unit_layout, base: Scene, return_fs: bool = False):
    """Exact static-belt optimum gain over FS, % (C, 2 orders), mean over the beats
    (and, with ``return_fs``, FS's mean static beat time (C, 2 orders), s).

    At speed 0 FS picks item i for slot i, so its beat time is the trace of the cost
    matrix; the optimum is its linear assignment (:mod:`deltasort_jax.planners.assignment`).
    """
    dtype = np.float64 if jax.config.jax_enable_x64 else np.float32
    phys = decode(cands, base.h_mm)
    lay = candidate_layouts(unit_layout, phys, base).astype(dtype)
    c, k = lay.shape[:2]
    out = np.zeros((c, len(ORDERS)))
    fs_mean = np.zeros((c, len(ORDERS)))
    for oi, order in enumerate(ORDERS):
        p = candidate_params(phys, order, 0.0, base, dtype)
        pk = jax.tree_util.tree_map(lambda x: np.repeat(x, k, axis=0), p)
        cost = np.asarray(static_costs(lay.reshape(c * k, *lay.shape[2:]), pk), np.float64)
        fs = np.trace(cost, axis1=1, axis2=2)
        opt, _ = assign(cost)
        out[:, oi] = ((fs - opt) / fs * 100).reshape(c, k).mean(-1)
        fs_mean[:, oi] = fs.reshape(c, k).mean(-1)
    return (out, fs_mean) if return_fs else out


# ---------------------------------------------------------------------------------
# the search
# ---------------------------------------------------------------------------------
def search(base: Scene, seed: int, n_random: int, generations: int, children: int, elite: int,
           beats: int, progress: bool = False, check_joints: bool = True):
    """Random search + cross-entropy refinement. Returns (candidates, scores, stats, stage).

    A candidate whose GRS moves (one beat per order, :func:`joint_peaks`) exceed the
    robot's joint acceleration or speed limit gets :data:`JOINT_PENALTY` added to its
    score, so every candidate within the limits ranks before every one beyond them
    (``check_joints=False``: not checked, every candidate counts as within them).
    """
    rng = np.random.default_rng(seed)
    unit = np.asarray(random_beats(jax.random.PRNGKey(seed), base, beats))
    total = (1 + n_random + generations * children) * beats * len(SPEEDS) * 4
    bar = progress_bar(total, "calibration", progress)
    parts, scores, stage, all_stats = [], [], [], []

    def evaluate(c: Candidates, tag: int):
        bt, picks = simulate_candidates(c, unit, base, progress=bar.update, return_picks=True)
        st = stats_of(bt)
        sc, _ = score_of(st)
        if check_joints:
            acc, spd, reach = joint_peaks(c, picks, base)
        else:
            acc, spd, reach = np.full(len(c), np.nan), np.full(len(c), np.nan), np.ones(len(c), bool)
        ok = reach & ~(acc > base.max_joint_accel_rad_s2) & ~(spd > base.max_joint_speed_rad_s)
        st["joint"] = {"accel": acc, "speed": spd, "ok": ok}
        parts.append(c)
        scores.append(np.where(ok, sc, sc + JOINT_PENALTY))  # feasible candidates rank first
        stage.append(np.full(len(c), tag))
        all_stats.append(st)

    evaluate(Candidates.concat([encode_scene(base), random_candidates(rng, n_random)]), 0)
    for gen in range(generations):
        cands = Candidates.concat(parts)
        sc = np.concatenate(scores)
        top = cands.take(np.argsort(sc)[:elite])
        mu, sd = top.u.mean(0), np.maximum(top.u.std(0), 0.02)
        u = np.clip(mu + sd * rng.standard_normal((children, len(CONT))), 0.0, 1.0)
        pick = rng.integers(0, len(top), children)
        mutate = rng.random((4, children)) < 0.1
        kids = Candidates(
            u,
            np.where(mutate[0], rng.integers(0, len(GRIDS), children), top.grid[pick]),
            np.where(mutate[1], rng.integers(0, 2, children), top.major[pick]),
            np.where(mutate[2], rng.integers(0, 2, children), top.flip[pick]),
            np.where(mutate[3], rng.integers(0, 2, children), top.fill[pick]),
        )
        evaluate(kids, gen + 1)
    bar.close()
    cands = Candidates.concat(parts)
    stats = {s: {k: np.concatenate([st[s][k] for st in all_stats]) for k in ("mean", "sd", "delta")}
             for s in STRATS}
    stats["joint"] = {k: np.concatenate([st["joint"][k] for st in all_stats]) for k in ("accel", "speed", "ok")}
    return cands, np.concatenate(scores), stats, np.concatenate(stage)


def max_gain_search(base: Scene, seed: int, n_random: int, generations: int, children: int, elite: int,
                    beats: int, fs_range_s=(26.0, 30.0)):
    """How large can the optimal gain over FS get anywhere in the search space?

    Maximises the static-belt optimal-assignment gain (the larger of the two orders')
    over the same space, random search + cross-entropy refinement, among scenes whose static
    FS beat time is within ``fs_range_s`` (the paper's FS beats take 27-29 s); cheap,
    no simulation (cost matrices and assignments only).

    Returns:
        (candidates, gains (C, 2) %, FS static mean beat time (C, 2) s).
    """
    rng = np.random.default_rng(seed + 7)
    unit = np.asarray(random_beats(jax.random.PRNGKey(seed + 3), base, beats))
    parts, gains, fss = [], [], []

    def evaluate(c):
        g, fs = static_gain(c, unit, base, return_fs=True)
        parts.append(c)
        gains.append(g)
        fss.append(fs)

    evaluate(Candidates.concat([encode_scene(base), random_candidates(rng, n_random)]))
    for _ in range(generations):
        cands = Candidates.concat(parts)
        g, fs = np.concatenate(gains), np.concatenate(fss)
        ok = (fs.mean(1) >= fs_range_s[0]) & (fs.mean(1) <= fs_range_s[1])
        obj = np.where(ok, g.max(1), -np.inf)
        top = cands.take(np.argsort(-obj)[:elite])
        mu, sd = top.u.mean(0), np.maximum(top.u.std(0), 0.02)
        pick = rng.integers(0, len(top), children)
        evaluate(Candidates(np.clip(mu + sd * rng.standard_normal((children, len(CONT))), 0, 1),
                            top.grid[pick], top.major[pick], top.flip[pick], top.fill[pick]))
    return Candidates.concat(parts), np.concatenate(gains), np.concatenate(fss)


def rescore(cands: Candidates, base: Scene, seed: int, beats: int, progress: bool = False):
    """Scores on fresh beats (seed + 1), and the full Table 3 speed grid."""
    unit = np.asarray(random_beats(jax.random.PRNGKey(seed + 1), base, beats))
    speeds = (6.0, 6.5, 7.0, 7.5, 8.0, 8.5)
    bt = simulate_candidates(cands, unit, base, speeds=speeds)
    st = stats_of(bt, speeds)
    sc, res = score_of(st)
    return sc, res, st, bt, speeds, unit


def run(out_dir, *, quick: bool, seed: int, progress: bool = True, scene=None, n_random: int | None = None,
        generations: int | None = None, beats: int | None = None, top_k: int | None = None) -> dict:
    """Calibration search: ``calibration.csv`` (every candidate, ranked), ``calibration_top.csv``
    (the top-k re-scored on fresh beats, beside the default), ``paper_fit.toml`` and
    ``calibration_summary.json`` in ``out_dir``.

    Args:
        quick: the sizes of :data:`deltasort_jax.studies.sizes.SIZES` ``["quick"]``: 40
            random candidates + 2 x 16 refined, 8 beats, top 2 re-scored on 24 beats, joint
            limits not checked (else ``["full"]``: 800 + 5 x 128, 24 beats, joint limits
            checked, top 5 on 150 beats).
        seed: search seed (numpy generator, layouts ``PRNGKey(seed)``; re-scoring on
            ``PRNGKey(seed + 1)``).
        scene: base scene (default ``paper``): the fixed parameters (h, v_max, workspace,
            lambda, ...) and the default candidate.
    """
    t0 = time.perf_counter()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    base = scene if isinstance(scene, Scene) else load_scene(scene)
    size = SIZES[profile_for(quick)]["calibration"]
    n_random = n_random if n_random is not None else size["n_random"]
    generations = generations if generations is not None else size["generations"]
    children, elite, rescore_beats = size["children"], size["elite"], size["rescore_beats"]
    n_beats = beats if beats is not None else size["beats"]
    top_k = top_k if top_k is not None else size["top_k"]
    for name, val, lo in (("n_random", n_random, 1), ("generations", generations, 0), ("beats", n_beats, 2),
                          ("top_k", top_k, 1)):
        if val < lo:
            raise ValueError(f"{name} must be >= {lo}, got {val}")
    cands, scores, stats, stage = search(base, seed, n_random, generations, children, elite, n_beats, progress,
                                         check_joints=not quick)
    t_search = time.perf_counter() - t0
    phys = decode(cands, base.h_mm)
    rank = np.argsort(np.argsort(scores, kind="stable"), kind="stable")
    df = _frame(phys)
    df.insert(0, "candidate", np.arange(len(cands)))
    df.insert(1, "stage", stage)
    df.insert(2, "rank", rank)
    df.insert(3, "score", scores)
    for s in STRATS:
        for k in ("mean", "sd", "delta"):
            df[f"{s}_{k}_s"] = stats[s][k]
    df["joint_accel_peak_rad_s2"] = stats["joint"]["accel"]
    df["joint_speed_peak_rad_s"] = stats["joint"]["speed"]
    df["within_joint_limits"] = stats["joint"]["ok"]
    atomic_write_csv(out / "calibration.csv", df.sort_values("rank"), float_format="%.6g")

    # the joint limits of the Delta robot (Table 1 arms, scene's joint speed / acceleration
    # limits): walk down the ranking and keep the first top_k candidates within them
    ranked = np.argsort(scores, kind="stable")
    joint = {}
    top = []
    # --quick skips the check: not "ok", not failed; such candidates are kept in the ranking
    unchecked = {"ok": None, "max_joint_accel_rad_s2": None, "max_joint_speed_rad_s": None,
                 "checked": False, "reason": "not checked (--quick)"}
    for ci in ranked[: size["joint_checked"]]:
        if ci == 0:
            continue
        joint[int(ci)] = unchecked if quick else joint_check(candidate_scene(phys, int(ci), base), beats=4,
                                                             seed=seed)
        if not joint[int(ci)]["checked"] or joint[int(ci)]["ok"]:
            top.append(int(ci))
        if len(top) == top_k:
            break
    joint[0] = unchecked if quick else joint_check(base, beats=4, seed=seed)
    sel = np.asarray([0] + top, dtype=int)
    sc2, res2, st2, bt2, speeds2, unit2 = rescore(cands.take(sel), base, seed, rescore_beats, progress)
    gains = static_gain(cands.take(sel), unit2, base)
    t_rescore = time.perf_counter() - t0 - t_search
    best_local = 1 + int(np.argmin(sc2[1:])) if len(sel) > 1 else 0
    if sc2[best_local] > sc2[0]:
        best_local = 0  # the default fits better on fresh beats: keep it
    rows = []
    for j, ci in enumerate(sel):
        r = {"candidate": int(ci), "is_default": bool(ci == 0), "search_score": float(scores[ci]),
             "search_rank": int(rank[ci]), "joint_ok": joint[int(ci)]["ok"],
             "max_joint_accel_rad_s2": joint[int(ci)]["max_joint_accel_rad_s2"],
             "max_joint_speed_rad_s": joint[int(ci)]["max_joint_speed_rad_s"],
             "rescore": float(sc2[j]), "static_opt_gain1_pct": float(gains[j, 0]),
             "static_opt_gain2_pct": float(gains[j, 1])}
        r.update({f"res_{n}": float(v) for n, v in zip(RESIDUAL_NAMES, res2[j], strict=True)})
        for si, s in enumerate(STRATS):
            for vi, v in enumerate(speeds2):
                r[f"{s}_bt_{v:g}_s"] = float(bt2[j, si, vi].mean())
            r[f"{s}_sd_7_s"] = float(st2[s]["sd"][j])
        rows.append(r)
    top_df = pd.DataFrame(rows)
    atomic_write_csv(out / "calibration_top.csv", top_df, float_format="%.6g")

    best_c = int(sel[best_local])
    best_scene = candidate_scene(phys, best_c, base) if best_c != 0 else base
    atomic_write_text(out / "paper_fit.toml", scene_toml(best_scene, phys, best_c, float(sc2[best_local]),
                                                         float(sc2[0]), seed))
    # can any scene of the space reach the paper's gains? maximise the static optimal gain
    mg_c, mg_g, mg_fs = max_gain_search(base, seed, *size["max_gain"])
    ok = (mg_fs.mean(1) >= 26.0) & (mg_fs.mean(1) <= 30.0)
    mg_i = int(np.argmax(np.where(ok, mg_g.max(1), -np.inf))) if ok.any() else int(np.argmax(mg_g.max(1)))
    mg_phys = decode(mg_c.take(np.array([mg_i])), base.h_mm)
    mg_scene = candidate_scene(mg_phys, 0, base, name="max_gain")
    # re-measure the chosen one on the fresh beats, with the simulated GRS as well
    g_re, fs_re = static_gain(mg_c.take(np.array([mg_i])), unit2, base, return_fs=True)
    bt_mg = simulate_candidates(mg_c.take(np.array([mg_i])), unit2[:min(len(unit2), 48)], base, speeds=(7.0,))
    atomic_write_text(out / "max_gain.toml", scene_toml(mg_scene, mg_phys, 0, math.nan, math.nan, seed).replace(
        "fitted to Tables 2-3", "of largest static optimal gain over FS (not a fit)"))
    targets = paper_targets()
    summary_kin = {name: _kinematic_check(sc_) for name, sc_ in (("best_fit", best_scene), ("max_gain", mg_scene))}
    summary = {
        "seed": seed, "quick": quick, "candidates": int(len(cands)), "beats_search": n_beats,
        "beats_rescore": rescore_beats, "bounds": BOUNDS_TEXT, "sigma": SIGMA,
        "targets": targets, "best_candidate": best_c, "best_is_default": best_c == 0,
        "best_rescore": float(sc2[best_local]), "default_rescore": float(sc2[0]),
        "best_residuals_sigma": dict(zip(RESIDUAL_NAMES, map(float, res2[best_local]), strict=True)),
        "default_residuals_sigma": dict(zip(RESIDUAL_NAMES, map(float, res2[0]), strict=True)),
        "best_stats": {s: {k: float(st2[s][k][best_local]) for k in ("mean", "sd", "delta")} for s in STRATS},
        "default_stats": {s: {k: float(st2[s][k][0]) for k in ("mean", "sd", "delta")} for s in STRATS},
        "best_scene": _jsonable(best_scene.to_dict()),
        "best_static_opt_gain_pct": {"1": float(gains[best_local, 0]), "2": float(gains[best_local, 1])},
        "default_static_opt_gain_pct": {"1": float(gains[0, 0]), "2": float(gains[0, 1])},
        "max_gain_search": {
            "candidates": int(len(mg_c)), "fs_static_range_s": [26.0, 30.0], "feasible": int(ok.sum()),
            "search_gain_pct": {"1": float(mg_g[mg_i, 0]), "2": float(mg_g[mg_i, 1])},
            "fresh_static_opt_gain_pct": {"1": float(g_re[0, 0]), "2": float(g_re[0, 1])},
            "fresh_static_fs_s": {"1": float(fs_re[0, 0]), "2": float(fs_re[0, 1])},
            "grs_gain_at_7_pct": {o: float((bt_mg[0, 2 * i, 0].mean() - bt_mg[0, 2 * i + 1, 0].mean())
                                           / bt_mg[0, 2 * i, 0].mean() * 100) for i, o in enumerate(("1", "2"))},
            "fs_at_7_s": {o: float(bt_mg[0, 2 * i, 0].mean()) for i, o in enumerate(("1", "2"))},
            "scene": _jsonable(mg_scene.to_dict()),
            "joint": unchecked if quick else joint_check(mg_scene, beats=4, seed=seed),
        },
        "paper_gain_pct": PAPER_GAINS_PCT,
        "kinematic_check": summary_kin,
        "share_within_joint_limits": float(np.mean(stats["joint"]["ok"])),
        "joint_limit_checked": len(joint) - 1, "joint_limit_failed": int(sum(v["checked"] and not v["ok"] for k, v in joint.items() if k)),
        "best_joint": joint[best_c], "default_joint": joint[0],
        "wall_s": {"search": round(t_search, 2), "rescore": round(t_rescore, 2),
                   "total": round(time.perf_counter() - t0, 2)},
    }
    atomic_write_text(out / SUMMARY, json_text(summary))
    return summary


def joint_check(scene: Scene, beats: int = 4, seed: int = 0) -> dict:
    """Do GRS's moves in this scene stay within the robot's joint speed and acceleration
    limits? Peaks over ``beats`` random beats per order at 7 mm/s
    (:func:`deltasort_jax.robot.trajectory.random_beats_peaks`: inverse kinematics along
    every bow, exact derivatives)."""
    acc, spd, reach = 0.0, 0.0, True
    for order in ORDERS:
        pk, valid, _ = random_beats_peaks(scene, beats, "greedy", order, seed=seed)
        valid = np.asarray(valid)
        acc = max(acc, float(np.asarray(pk.accel)[valid].max()))
        spd = max(spd, float(np.asarray(pk.speed)[valid].max()))
        reach = reach and bool(np.asarray(pk.reachable)[valid].all())
    ok = reach and acc <= scene.max_joint_accel_rad_s2 and spd <= scene.max_joint_speed_rad_s
    return {"ok": bool(ok), "max_joint_accel_rad_s2": acc, "max_joint_speed_rad_s": spd, "reachable": reach,
            "checked": True}


def _kinematic_check(scene: Scene) -> str:
    """Are all slots, the item band's corners and O reachable by the Delta robot of Table 1
    (inverse kinematics at the working height, :func:`deltasort_jax.robot.kinematics.check_points`)?"""
    band = [(x, y) for x in (scene.x_min_mm, scene.x_max_mm) for y in (scene.belt_y_min_mm, scene.belt_y_max_mm)]
    xy = np.concatenate([scene.slots(o) for o in ORDERS] + [np.asarray(band), np.asarray([scene.start_xy_mm])])
    pts = np.concatenate([xy, np.full((len(xy), 1), scene.work_z_mm)], axis=1)
    try:
        check_points(pts, scene, what="scene point")
    except ValueError as exc:
        return f"not reachable: {exc}"
    return "all slots, item-band corners and O reachable (IK at work_z_mm)"


def _jsonable(d):
    return json.loads(json.dumps(d, default=lambda o: o.tolist() if hasattr(o, "tolist") else str(o)))


def _frame(phys: dict):
    cols = {}
    for k, v in phys.items():
        v = np.asarray(v)
        if v.ndim == 2:
            cols[f"{k}_0"], cols[f"{k}_1"] = v[:, 0], v[:, 1]
        else:
            cols[k] = v
    return pd.DataFrame(cols)


def scene_toml(scene: Scene, phys: dict, ci: int, score: float, default_score: float, seed: int) -> str:
    """The best candidate as a preset TOML (``preset = "paper"`` plus the fitted keys)."""
    d = scene.to_dict()
    keys = ("a_max_mm_s2", "corner_radius_mm", "pick_dwell_s", "place_dwell_s", "start_xy_mm",
            "belt_y_min_mm", "belt_y_max_mm", "box_center_xy_mm", "box_rows", "box_cols", "box_pitch_x_mm",
            "box_pitch_y_mm", "box_fill")
    fmt = lambda v: (f"[{', '.join(f'{x:.4f}' for x in v)}]" if isinstance(v, (list, tuple))
                     else f'"{v}"' if isinstance(v, str) else (str(v) if isinstance(v, int) else f"{v:.6g}"))
    lines = [
        f"# Scene fitted to Tables 2-3 of Zhang et al. (2018) by `deltasort calibrate --seed {seed}`",
        f"# (candidate {ci}; weighted squared error {score:.2f} vs {default_score:.2f} for the default `paper`",
        "# scene on the same fresh beats; see results/REPORT.md, 'Calibration').",
        f"# belt (350 mm wide): y in [{phys['belt_lower_edge_mm'][ci]:.1f}, {phys['belt_lower_edge_mm'][ci] + 350:.1f}] mm;"
        f" box {phys['box_gap_mm'][ci]:.1f} mm above its edge.",
        f"# numbering (Fig. 5): by {phys['numbering'][ci]}, order 1 from the "
        + ("far side/upstream" if int(phys["flip"][ci]) else "belt side/downstream") + " end.",
        'preset = "paper"',
        f'name = "{scene.name}"',
    ]
    lines += [f"{k} = {fmt(d[k])}" for k in keys]
    if scene.slots_override_mm:
        lines.append("")
        lines.append("[slots_mm]")
        for order, slots in scene.slots_override_mm:
            body = ", ".join(f"[{x:.4f}, {y:.4f}]" for x, y in slots)
            lines.append(f"{order} = [{body}]")
    return "\n".join(lines) + "\n"
