"""Animation of a run from its event log: ``deltasort animate`` (``docs/formats.md#animation``).

Rendering only: every position drawn comes from an event log (``docs/formats.md#event-log``;
one robot, or a line of robots with a ``robot`` column) and the scene's geometry; the gripper's
motion between logged points is the one physics of :mod:`deltasort_jax.model.motion` (the bow
of eqs. 2-3 travelled with the modified trapezoidal law of eq. 17).

What a frame at clock ``t`` shows (top view, the belt moving in -x):

* the belt (``belt_width_mm`` around the item band's centre line) with marks that move at the
  belt speed ``v`` (``speed_mm_s``, default the scene's ``belt_speed_mm_s``: the log does not
  carry it);
* each robot's workspace rectangle and box (slot grid), shifted by its ``base_x_mm``;
* every item of the log as a disc of ``item_diameter_mm``. An item's belt position is known
  only from its row: before its pick (or loss) time it is at ``pick_x + v (t_pick - t)``. A
  picked item then rides with its robot's gripper to its slot, stays there in the robot's
  colour, and leaves with its box (when the robot starts its next box). A lost item is drawn
  on at ``x_loss - v (t - t_loss)``, coloured by its cause from its loss time on; ``x_loss``
  is the most downstream window's ``x_min`` (the log holds only the time) and its y the
  item's logged ``pick_y_mm`` where a row has one (a failed attempt), else the item band's
  centre line;
* each robot's gripper: the pick move from its previous point (``start_xy_mm`` for the first)
  between ``t_start_s`` and ``t_pick_s``, the place move between ``t_pick_s + pick_dwell_s``
  and ``t_place_s``, each along the straight line of the xy plane with the bow's horizontal
  progress at the motion law's arc length (the law's duration stretched onto the logged
  interval, so the gripper is at the logged points at the logged times);
* a clock, and per robot its box number and fill.
"""

from __future__ import annotations

import math
import shutil
import tempfile
from pathlib import Path
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import pandas as pd
from matplotlib.animation import FFMpegWriter, PillowWriter
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.collections import EllipseCollection, LineCollection
from matplotlib.colors import to_rgba
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Rectangle
from PIL import Image

from ..engine.events import EVENT_STATUSES
from ..engine.frontend import CAUSES
from ..files import atomic_write
from ..model import motion
from ..model.scene import ORDERS, Scene

# output formats by suffix
FORMATS = (".gif", ".mp4")
MAX_FRAMES = 20_000  # a larger request is a mistake in --fps / --speed-up / the interval
DPI_RANGE = (10, 600)
FIG_HEIGHT_IN = 4.2  # the figure's height; its top BAND_IN holds the clock and the legend
BAND_IN = 0.6
FPS_MAX = 100.0  # a GIF's frame delay counts in 10 ms
GIF_MAX_BYTES = 2 * 2**30  # the frames a GIF may hold in memory before it is written
# item states of frame_state's "item_state"
ITEM_STATES = ("belt", "carried", "boxed", "gone", "lost")
BELT, CARRIED, BOXED, GONE, LOST = range(len(ITEM_STATES))
ROBOT_COLORS = ("#1f77b4", "#2ca02c", "#9467bd", "#8c564b", "#17becf", "#bcbd22", "#e377c2", "#7f7f7f")
CAUSE_COLORS = {"passed": "#d62728", "undetected": "#7f0000", "merged": "#ff7f0e", "pick_failed": "#ff1493"}
BELT_ITEM_COLOR = "#9a9a9a"
BELT_MARK_PITCH_MM = 50.0
# option names in messages: the Python API's parameters, or the CLI's flags
API_NAMES = {"events": "events", "scene": "scene", "out": "out", "fps": "fps", "speed_up": "speed_up",
             "t0": "t0", "t1": "t1", "base_x_mm": "base_x_mm", "dpi": "dpi", "speed_mm_s": "speed_mm_s"}
CLI_NAMES = {"events": "--events", "scene": "--scene", "out": "--out", "fps": "--fps", "speed_up": "--speed-up",
             "t0": "--from-s", "t1": "--to-s", "base_x_mm": "--base-x-mm", "dpi": "--dpi", "speed_mm_s": "--speed"}
_ATTEMPTS = ("picked", "pick_failed", "phantom")  # rows that hold a gripper move
_TOL_S = 1e-6  # float slack of logged times, s


class Track(NamedTuple):
    """Everything a frame needs, prepared once from a log by :func:`prepare` (mm, s).

    M items (every item a ``picked`` or ``missed`` row names), K robots, P_max gripper moves of
    the busiest robot (the others padded with ``t_from_s = +inf``), N slots per box.
    """

    item: np.ndarray  # (M,) global item index
    robot: np.ndarray  # (M,) robot that placed it; -1: lost
    t_pick_s: np.ndarray  # (M,) pick time; a lost item's loss time
    pick_xy_mm: np.ndarray  # (M, 2) pick point; a lost item's assumed loss point
    t_place_s: np.ndarray  # (M,) place time; inf if lost
    place_xy_mm: np.ndarray  # (M, 2) its slot; NaN if lost
    box_end_s: np.ndarray  # (M,) when its box leaves (its robot starts the next box); inf: never
    cause: np.ndarray  # (M,) index into CAUSES; -1: not lost
    box_beat: np.ndarray  # (M,) its box number (the row's beat); -1 if lost
    t_from_s: np.ndarray  # (K, P_max) start of each gripper move, in time order
    t_to_s: np.ndarray  # (K, P_max) its end
    from_xy_mm: np.ndarray  # (K, P_max, 2) where it starts
    to_xy_mm: np.ndarray  # (K, P_max, 2) where it ends
    base_x_mm: np.ndarray  # (K,) workspace shift along x
    start_xy_mm: np.ndarray  # (K, 2) the gripper before its first move
    slots_xy_mm: np.ndarray  # (K, N, 2) each robot's slots, global frame
    speed_mm_s: float  # belt speed
    t_first_s: float  # the log's first time
    t_last_s: float  # and its last


# ---------------------------------------------------------------------------------
# the log -> a Track
# ---------------------------------------------------------------------------------
def _numeric(df: pd.DataFrame, rows: np.ndarray, cols, what: str, names) -> None:
    """Columns ``cols`` of the rows ``rows`` are numeric and finite, else a ValueError naming the row."""
    for col in cols:
        v = pd.to_numeric(df[col], errors="coerce").to_numpy(np.float64)
        bad = rows & ~np.isfinite(v)
        if bad.any():
            i = int(np.argmax(bad))
            raise ValueError(f"{names['events']}: row {df.index[i]} ({what}), column {col}: must be a finite "
                             f"number, got {df[col].iloc[i]!r}")


def _col(df: pd.DataFrame, name: str) -> np.ndarray:
    return pd.to_numeric(df[name], errors="coerce").to_numpy(np.float64)


def prepare(events: pd.DataFrame, scene: Scene, base_x_mm=None, speed_mm_s: float | None = None,
            names: dict[str, str] = API_NAMES) -> Track:
    """Check an event log against a scene and turn it into a :class:`Track`.

    Args:
        events: an event log (``docs/formats.md#event-log``), optionally with a ``robot``
            column (0 = most upstream; absent: one robot).
        scene: the log's scene (workspace, slots, dwells, motion law, item diameter).
        base_x_mm: (K,) each robot's workspace shift along x, mm; None infers robot r's
            as the mean of ``place_x_mm - slot_x`` over its picked rows.
        speed_mm_s: belt speed, mm/s (None: the scene's ``belt_speed_mm_s``).
        names: how the options are named in messages (:data:`API_NAMES`, :data:`CLI_NAMES`).
    Returns:
        The Track.
    Raises:
        ValueError: no rows, a missing column, an unknown status or order, a non-finite
            field, a slot outside the scene's slot list, place points off the scene's
            slots, overlapping moves of one robot (a single-mode log of several beats),
            a robot whose base_x cannot be inferred, a bad ``base_x_mm`` or speed.
    """
    ev = names["events"]
    need = ("beat", "slot", "item", "status", "t_start_s", "t_pick_s", "pick_x_mm", "pick_y_mm",
            "t_place_s", "place_x_mm", "place_y_mm", "order")
    missing = [c for c in need if c not in events.columns]
    if missing:
        raise ValueError(f"{ev}: missing columns {missing}; need {list(need)}")
    if len(events) == 0:
        raise ValueError(f"{ev}: the log has no rows")
    df = events.reset_index(drop=True)
    status = df["status"].astype(str).to_numpy()
    unknown = ~np.isin(status, EVENT_STATUSES)
    if unknown.any():
        i = int(np.argmax(unknown))
        raise ValueError(f"{ev}: row {i}, column status: must be one of {EVENT_STATUSES}, got {status[i]!r}")
    picked, missed = status == "picked", status == "missed"
    attempt = np.isin(status, _ATTEMPTS)
    _numeric(df, attempt, ("beat", "item", "t_start_s", "t_pick_s", "pick_x_mm", "pick_y_mm"), "a pick", names)
    _numeric(df, picked, ("slot", "t_place_s", "place_x_mm", "place_y_mm"), "picked", names)
    _numeric(df, missed, ("item", "t_pick_s"), "missed", names)
    if "robot" in df.columns:
        _numeric(df, np.ones(len(df), bool), ("robot",), "robot", names)
        robot = _col(df, "robot")
        bad = (robot < 0) | (robot != np.floor(robot)) | (robot > 255)
        if bad.any():
            i = int(np.argmax(bad))
            raise ValueError(f"{ev}: row {i}, column robot: must be an integer in [0, 255], got {robot[i]:g}")
        robot = robot.astype(np.int64)
    else:
        robot = np.zeros(len(df), np.int64)
    n_robots = int(robot.max()) + 1
    item = np.nan_to_num(_col(df, "item"), nan=-1).astype(np.int64)

    # each robot's order and slots
    orders = []
    for r in range(n_robots):  # K robots (a handful), not items
        rows = (robot == r) & picked
        order = str(df["order"][rows].iloc[0]) if rows.any() else ORDERS[0]
        if order not in ORDERS:
            raise ValueError(f"{ev}: robot {r}: column order must be one of {ORDERS}, got {order!r}")
        orders.append(order)
    slots_local = np.stack([scene.slots(o) for o in orders])  # (K, N, 2)
    n_slots = slots_local.shape[1]
    slot = np.nan_to_num(_col(df, "slot"), nan=-1)
    bad = picked & ((slot < 0) | (slot >= n_slots) | (slot != np.floor(slot)))
    if bad.any():
        i = int(np.argmax(bad))
        raise ValueError(f"{ev}: row {i}, column slot: must be an integer in [0, {n_slots}) (the scene's slots), "
                         f"got {slot[i]:g}; is {names['scene']} the log's scene?")
    slot = slot.astype(np.int64)
    place_x, place_y = _col(df, "place_x_mm"), _col(df, "place_y_mm")
    slot_xy = slots_local[robot, np.maximum(slot, 0)]  # (rows, 2)
    off_x = np.where(picked, place_x - slot_xy[:, 0], np.nan)
    off_y = np.where(picked, place_y - slot_xy[:, 1], 0.0)
    if np.nanmax(np.abs(off_y), initial=0.0) > 1.0:
        i = int(np.nanargmax(np.abs(off_y)))
        raise ValueError(f"{ev}: row {i}: place_y_mm {place_y[i]:g} is not the y of slot {slot[i]} of the scene "
                         f"({slot_xy[i, 1]:g}, order {orders[robot[i]]}); is {names['scene']} the log's scene?")
    counts = np.bincount(robot[picked], minlength=n_robots)
    inferred = np.bincount(robot[picked], weights=off_x[picked], minlength=n_robots) / np.maximum(counts, 1)
    if base_x_mm is None:
        if (counts == 0).any():
            r = int(np.argmin(counts))
            raise ValueError(f"{names['base_x_mm']}: robot {r} has no picked row to infer its base_x_mm from; "
                             f"give {n_robots} values")
        spread = np.abs(off_x - inferred[robot])
        if np.nanmax(spread, initial=0.0) > 1.0:
            i = int(np.nanargmax(spread))
            raise ValueError(f"{ev}: row {i}: place_x_mm {place_x[i]:g} is {spread[i]:.3g} mm off robot "
                             f"{robot[i]}'s slot {slot[i]} at the base_x its other rows give; is "
                             f"{names['scene']} the log's scene?")
        base = inferred
    else:
        base = np.atleast_1d(np.asarray(base_x_mm, dtype=np.float64))
        if base.ndim != 1 or len(base) != n_robots:
            raise ValueError(f"{names['base_x_mm']}: needs one value per robot of the log ({n_robots}), "
                             f"got {len(base)}")
        if not np.isfinite(base).all() or np.abs(base).max() > 1e5:
            raise ValueError(f"{names['base_x_mm']}: values must be finite, in [-1e5, 1e5] mm, got {base.tolist()}")
    speed = float(scene.belt_speed_mm_s if speed_mm_s is None else speed_mm_s)
    if not (math.isfinite(speed) and 0.0 < speed <= scene.max_belt_speed_mm_s):
        raise ValueError(f"{names['speed_mm_s']}: the belt speed must be in (0, {scene.max_belt_speed_mm_s:.6g}] "
                         f"mm/s, got {speed_mm_s}")

    t_start, t_pick, t_place = _col(df, "t_start_s"), _col(df, "t_pick_s"), _col(df, "t_place_s")
    pick_x, pick_y = _col(df, "pick_x_mm"), _col(df, "pick_y_mm")
    beat = np.nan_to_num(_col(df, "beat"), nan=-1).astype(np.int64)

    # gripper moves per robot, in time order: pick move of every attempt, place move of a pick
    idx = np.nonzero(attempt)[0]
    idx = idx[np.lexsort((t_start[idx], robot[idx]))]
    m_robot, m_pick = robot[idx], picked[idx]
    end_s = np.where(m_pick, t_place[idx], t_pick[idx] + scene.pick_dwell_s)
    same = m_robot[1:] == m_robot[:-1]
    overlap = same & (t_start[idx][1:] < end_s[:-1] - _TOL_S)
    if overlap.any():
        j = int(np.argmax(overlap))
        raise ValueError(f"{ev}: rows {idx[j]} and {idx[j + 1]}: robot {m_robot[j]}'s moves overlap in time (a "
                         f"--mode single log of several beats, each on its own clock?); animate a continuous "
                         f"or line log, or one beat")
    start_xy = np.asarray(scene.start_xy_mm, np.float64)[None, :] + np.stack([base, np.zeros(n_robots)], -1)
    pick_pt = np.stack([pick_x[idx], pick_y[idx]], -1)
    place_pt = np.stack([place_x[idx], place_y[idx]], -1)
    # the point each attempt leaves from: the previous attempt's slot (or pick point), else the start
    last_pt = np.where(m_pick[:, None], place_pt, pick_pt)
    prev_pt = np.concatenate([start_xy[m_robot[:1]], last_pt[:-1]])
    first = np.concatenate([[True], ~same])
    prev_pt[first] = start_xy[m_robot[first]]
    # moves: (pick of each attempt) then (place of each pick), gathered per robot
    mv_robot = np.concatenate([m_robot, m_robot[m_pick]])
    mv_from_t = np.concatenate([t_start[idx], t_pick[idx][m_pick] + scene.pick_dwell_s])
    mv_to_t = np.concatenate([t_pick[idx], t_place[idx][m_pick]])
    mv_from = np.concatenate([prev_pt, pick_pt[m_pick]])
    mv_to = np.concatenate([pick_pt, place_pt[m_pick]])
    o = np.lexsort((mv_from_t, mv_robot))
    mv_robot, mv_from_t, mv_to_t, mv_from, mv_to = mv_robot[o], mv_from_t[o], mv_to_t[o], mv_from[o], mv_to[o]
    per = np.bincount(mv_robot, minlength=n_robots)
    p_max = max(int(per.max(initial=0)), 1)
    col = np.arange(len(mv_robot)) - np.concatenate([[0], np.cumsum(per)[:-1]])[mv_robot]
    t_from_pad = np.full((n_robots, p_max), np.inf)
    t_to_pad = np.full((n_robots, p_max), np.inf)
    from_pad = np.zeros((n_robots, p_max, 2))
    to_pad = np.zeros((n_robots, p_max, 2))
    t_from_pad[mv_robot, col], t_to_pad[mv_robot, col] = mv_from_t, np.maximum(mv_to_t, mv_from_t)
    from_pad[mv_robot, col], to_pad[mv_robot, col] = mv_from, mv_to

    # items: the picked rows, then the lost items that no row placed
    p_idx = np.nonzero(picked)[0]
    lost_idx = np.nonzero(missed & ~np.isin(item, item[p_idx]))[0]
    lost_idx = lost_idx[~pd.Series(item[lost_idx]).duplicated().to_numpy()]
    # a lost item's y: a logged pick_y of any of its rows (a failed attempt), else the band's centre
    ys = pd.Series(pick_y[attempt], index=item[attempt]).groupby(level=0).first()
    centre_y = 0.5 * (scene.belt_y_min_mm + scene.belt_y_max_mm)
    lost_y = ys.reindex(item[lost_idx]).to_numpy(np.float64)
    lost_y = np.where(np.isfinite(pick_y[lost_idx]), pick_y[lost_idx], lost_y)
    lost_y = np.where(np.isfinite(lost_y), lost_y, centre_y)
    x_loss = float(base.min() + scene.x_min_mm)
    # a missed row without a cause (a log of before the column): passed, as with perfect sensing
    causes = (df["cause"].astype(object).where(df["cause"].notna(), "passed").astype(str).to_numpy()[lost_idx] if "cause" in df.columns
              else np.full(len(lost_idx), "passed"))
    cause_code = pd.Categorical(causes, categories=list(CAUSES)).codes.astype(np.int64)
    if (cause_code < 0).any():
        j = int(np.argmax(cause_code < 0))
        raise ValueError(f"{ev}: row {lost_idx[j]}, column cause: must be one of {CAUSES}, got {causes[j]!r}")
    # a box leaves when its robot starts its next box (the first attempt of a later beat)
    first_start = (pd.DataFrame({"r": robot[attempt], "b": beat[attempt], "t": t_start[attempt]})
                   .groupby(["r", "b"], sort=True)["t"].min().reset_index())
    first_start["end"] = first_start.groupby("r")["t"].shift(-1).fillna(np.inf)
    box_end = (pd.DataFrame({"r": robot[p_idx], "b": beat[p_idx]})
               .merge(first_start, on=["r", "b"], how="left")["end"].to_numpy(np.float64))

    times = np.concatenate([t_start[attempt], t_pick[attempt | missed], t_place[picked]])
    return Track(
        item=np.concatenate([item[p_idx], item[lost_idx]]),
        robot=np.concatenate([robot[p_idx], np.full(len(lost_idx), -1)]),
        t_pick_s=np.concatenate([t_pick[p_idx], t_pick[lost_idx]]),
        pick_xy_mm=np.concatenate([np.stack([pick_x[p_idx], pick_y[p_idx]], -1),
                                   np.stack([np.full(len(lost_idx), x_loss), lost_y], -1)]),
        t_place_s=np.concatenate([t_place[p_idx], np.full(len(lost_idx), np.inf)]),
        place_xy_mm=np.concatenate([np.stack([place_x[p_idx], place_y[p_idx]], -1),
                                    np.full((len(lost_idx), 2), np.nan)]),
        box_end_s=np.concatenate([box_end, np.full(len(lost_idx), np.inf)]),
        cause=np.concatenate([np.full(len(p_idx), -1), cause_code]),
        box_beat=np.concatenate([beat[p_idx], np.full(len(lost_idx), -1)]),
        t_from_s=t_from_pad, t_to_s=t_to_pad, from_xy_mm=from_pad, to_xy_mm=to_pad,
        base_x_mm=base, start_xy_mm=start_xy,
        slots_xy_mm=slots_local + np.stack([base, np.zeros(n_robots)], -1)[:, None, :],
        speed_mm_s=speed, t_first_s=float(np.nanmin(times)), t_last_s=float(np.nanmax(times)),
    )


# ---------------------------------------------------------------------------------
# one frame
# ---------------------------------------------------------------------------------
@jax.jit
def _move_xy(frac, from_xy, to_xy, h_mm, corner_radius_mm, v_max_mm_s, a_max_mm_s2):
    """Gripper xy part-way through bow moves.

    Args:
        frac: (Q,) elapsed fraction of each move's logged interval, in [0, 1].
        from_xy, to_xy: (Q, 2) the moves' end points, mm.
        h_mm, corner_radius_mm, v_max_mm_s, a_max_mm_s2: the scene's bow and motion law.
    Returns:
        (Q, 2) xy, mm: the bow's point at the motion law's arc length after ``frac`` of its
        duration (eq. 17's law, eqs. 2-3's bow).
    """
    d = jnp.linalg.norm(to_xy - from_xy, axis=-1)
    path = motion.bow_path_length(d, h_mm, corner_radius_mm)
    dur = motion.modified_trapezoid_duration(path, v_max_mm_s, a_max_mm_s2)
    s, _, _, _ = motion.modified_trapezoid_profile(frac * dur, path, v_max_mm_s, a_max_mm_s2)
    point = jax.vmap(motion.bow_point, in_axes=(0, 0, 0, None, None, None))(
        s, from_xy, to_xy, 0.0, h_mm, corner_radius_mm)
    return point[:, :2]


def gripper_xy(track: Track, scene: Scene, t: float) -> np.ndarray:
    """(K, 2) every robot's gripper xy at clock ``t`` (s), mm."""
    n_robots = len(track.base_x_mm)
    started = track.t_from_s <= t  # (K, P): moves begun by t
    k = started.sum(axis=1) - 1  # the latest begun move, -1: none yet
    rows = np.arange(n_robots)
    kk = np.maximum(k, 0)
    t_a, t_b = track.t_from_s[rows, kk], track.t_to_s[rows, kk]
    span = np.where(t_b > t_a, t_b - t_a, 1.0)
    frac = np.where(k >= 0, np.clip((t - t_a) / span, 0.0, 1.0), 1.0)
    frm = np.where(k[:, None] >= 0, track.from_xy_mm[rows, kk], track.start_xy_mm)
    to = np.where(k[:, None] >= 0, track.to_xy_mm[rows, kk], track.start_xy_mm)
    xy = np.asarray(_move_xy(frac, frm, to, scene.h_mm, scene.corner_radius_mm, scene.v_max_mm_s,
                             scene.a_max_mm_s2), np.float64)
    # at the ends exactly the logged points (the float32 law may stop a hair short)
    xy = np.where((frac >= 1.0)[:, None], to, np.where((frac <= 0.0)[:, None], frm, xy))
    return xy


def _state(track: Track, scene: Scene, t: float) -> dict[str, Any]:
    grip = gripper_xy(track, scene, t)
    lost = track.cause >= 0
    before = t < track.t_pick_s
    on_belt = before | lost
    carried = ~on_belt & (t < track.t_place_s)
    boxed = ~on_belt & ~carried & (t < track.box_end_s)
    state = np.select([lost & ~before, on_belt, carried, boxed], [LOST, BELT, CARRIED, BOXED], GONE)
    belt_xy = track.pick_xy_mm + np.stack([track.speed_mm_s * (track.t_pick_s - t),
                                           np.zeros_like(track.t_pick_s)], -1)
    xy = np.select([on_belt[:, None], carried[:, None], boxed[:, None]],
                   [belt_xy, grip[np.maximum(track.robot, 0)], track.place_xy_mm], np.nan)
    n_robots = len(track.base_x_mm)
    # the colours: robot's when carried or boxed, the cause's when lost, grey on the belt
    rgba = np.zeros((len(track.item), 4))
    robot_rgba = np.asarray([to_rgba(ROBOT_COLORS[r % len(ROBOT_COLORS)]) for r in range(n_robots)])
    cause_rgba = np.asarray([to_rgba(CAUSE_COLORS[c]) for c in CAUSES])
    rgba[:] = to_rgba(BELT_ITEM_COLOR)
    held = (state == CARRIED) | (state == BOXED)
    rgba[held] = robot_rgba[track.robot[held]]
    rgba[state == LOST] = cause_rgba[track.cause[state == LOST]]
    rgba[state == GONE] = 0.0
    # each robot's box: the beat of its newest boxed item, and how many it holds
    boxed_r = track.robot[state == BOXED]
    fill = np.bincount(boxed_r, minlength=n_robots)
    box = np.full(n_robots, -1)
    np.maximum.at(box, boxed_r, track.box_beat[state == BOXED])
    return {
        "t_s": float(t), "item": track.item, "item_xy_mm": xy, "item_rgba": rgba, "item_state": state,
        "gripper_xy_mm": grip, "box_fill": fill, "box_beat": box, "base_x_mm": track.base_x_mm,
        "lost": int((state == LOST).sum()), "placed": int((track.t_place_s <= t).sum()),
    }


def frame_state(events: pd.DataFrame, scene: Scene, t: float, base_x_mm=None, *,
                speed_mm_s: float | None = None) -> dict[str, Any]:
    """What the animation draws at clock ``t``.

    Args:
        events: an event log (:func:`prepare`).
        scene: its scene.
        t: the clock, s.
        base_x_mm: (K,) robot base shifts, mm (None: inferred, :func:`prepare`).
        speed_mm_s: belt speed, mm/s (None: the scene's).
    Returns:
        ``t_s``; per item (M, the log's items): ``item`` (M,) index, ``item_xy_mm`` (M, 2)
        (NaN when gone with its box), ``item_rgba`` (M, 4), ``item_state`` (M,) index into
        :data:`ITEM_STATES`; per robot: ``gripper_xy_mm`` (K, 2), ``box_fill`` (K,) items in the
        box shown, ``box_beat`` (K,) its box number (-1: empty), ``base_x_mm`` (K,); and the
        counts ``lost`` (items lost by ``t``) and ``placed``.
    """
    return _state(prepare(events, scene, base_x_mm, speed_mm_s), scene, float(t))


# ---------------------------------------------------------------------------------
# the animation
# ---------------------------------------------------------------------------------
def frame_times(t0: float, t1: float, fps: float, speed_up: float) -> np.ndarray:
    """Clock of every frame, s: ``t0, t0 + dt, ...`` up to ``t1`` with ``dt = speed_up / fps``."""
    dt = speed_up / fps
    n = int(math.floor((t1 - t0) / dt + 1e-9)) + 1
    return t0 + dt * np.arange(n)


def check_options(out, *, fps: float, speed_up: float, t0: float | None, t1: float | None, dpi: int,
                  names: dict[str, str] = API_NAMES) -> Path:
    """Check the options that need no log (before anything is read or drawn).

    Returns:
        ``Path(out)``.
    Raises:
        ValueError: naming the option and its allowed range.
    """
    out = Path(out)
    if out.suffix.lower() not in FORMATS:
        raise ValueError(f"{names['out']} {out}: the suffix must be one of {', '.join(FORMATS)}")
    if out.suffix.lower() == ".mp4" and not FFMpegWriter.isAvailable():
        raise ValueError(f"{names['out']} {out}: .mp4 needs ffmpeg on the PATH (not found); write a .gif")
    for key, v, hi in (("fps", fps, FPS_MAX), ("speed_up", speed_up, 1e6)):
        if not (isinstance(v, (int, float)) and math.isfinite(v) and 0.0 < v <= hi):
            raise ValueError(f"{names[key]} must be a number in (0, {hi:g}], got {v}")
    for key, v in (("t0", t0), ("t1", t1)):
        if v is not None and not (isinstance(v, (int, float)) and math.isfinite(v)):
            raise ValueError(f"{names[key]} must be a finite time, s, got {v}")
    if t0 is not None and t1 is not None and not t1 > t0:
        raise ValueError(f"{names['t1']} must be > {names['t0']}, got {t1} <= {t0}")
    if not (isinstance(dpi, int) and DPI_RANGE[0] <= dpi <= DPI_RANGE[1]):
        raise ValueError(f"{names['dpi']} must be an integer in [{DPI_RANGE[0]}, {DPI_RANGE[1]}], got {dpi}")
    return out


class _PaletteGifWriter(PillowWriter):
    """matplotlib's :class:`~matplotlib.animation.PillowWriter`, each frame kept as the palette
    image Pillow's GIF encoder makes of it anyway (``convert("P", ADAPTIVE)``): the same file,
    a third of the memory."""

    def grab_frame(self, **savefig_kwargs):
        super().grab_frame(**savefig_kwargs)
        if self._frames[-1].mode == "RGB":
            self._frames[-1] = self._frames[-1].convert("P", palette=Image.Palette.ADAPTIVE)


def _interval(track: Track, t0, t1, fps, speed_up, names) -> np.ndarray:
    lo = track.t_first_s if t0 is None else float(t0)
    hi = track.t_last_s if t1 is None else float(t1)
    if not hi > lo:
        which = names["t1"] if t1 is not None else names["t0"]
        raise ValueError(f"{which}: the interval [{lo:g}, {hi:g}] s is empty (the log runs from "
                         f"{track.t_first_s:g} to {track.t_last_s:g} s); need {names['t1']} > {names['t0']}")
    n = int(math.floor((hi - lo) / (speed_up / fps) + 1e-9)) + 1
    if n > MAX_FRAMES:
        raise ValueError(f"{names['speed_up']}: {n} frames > {MAX_FRAMES}; raise {names['speed_up']}, lower "
                         f"{names['fps']} or narrow [{names['t0']}, {names['t1']}]")
    return frame_times(lo, hi, fps, speed_up)


def _extent(track: Track, scene: Scene) -> dict[str, float]:
    """The drawn region (mm) and the figure's width (in)."""
    x_lo = float(track.base_x_mm.min() + scene.x_min_mm)
    x_hi = float(track.base_x_mm.max() + scene.x_max_mm)
    pad = 0.08 * (scene.x_max_mm - scene.x_min_mm)
    x_lo, x_hi = x_lo - pad, x_hi + pad
    centre = 0.5 * (scene.belt_y_min_mm + scene.belt_y_max_mm)
    belt_lo = min(centre - 0.5 * scene.belt_width_mm, scene.belt_y_min_mm)
    belt_hi = max(centre + 0.5 * scene.belt_width_mm, scene.belt_y_max_mm)
    pitch = max(scene.box_pitch_x_mm, scene.box_pitch_y_mm)
    y_lo = min(scene.y_min_mm, belt_lo, float(track.slots_xy_mm[..., 1].min()) - pitch) - pad
    y_hi = max(scene.y_max_mm, belt_hi, float(track.slots_xy_mm[..., 1].max()) + pitch) + pad
    width = float(np.clip((FIG_HEIGHT_IN - BAND_IN) * (x_hi - x_lo) / (y_hi - y_lo), 4.0, 16.0))
    return {"x_lo": x_lo, "x_hi": x_hi, "y_lo": y_lo, "y_hi": y_hi, "belt_lo": belt_lo, "belt_hi": belt_hi,
            "pitch": pitch, "width_in": width}


def _build_figure(track: Track, scene: Scene, dpi: int):
    """The static drawing and the artists a frame updates."""
    n_robots = len(track.base_x_mm)
    e = _extent(track, scene)
    x_lo, x_hi, y_lo, y_hi, belt_lo, belt_hi, pitch = (e[k] for k in ("x_lo", "x_hi", "y_lo", "y_hi", "belt_lo",
                                                                      "belt_hi", "pitch"))
    plot_h = FIG_HEIGHT_IN - BAND_IN
    fig = Figure(figsize=(e["width_in"], FIG_HEIGHT_IN), dpi=dpi)
    FigureCanvasAgg(fig)
    ax = fig.add_axes((0.0, 0.0, 1.0, plot_h / FIG_HEIGHT_IN))
    ax.set_xlim(x_lo, x_hi)
    ax.set_ylim(y_lo, y_hi)
    ax.set_aspect("equal")
    ax.set_axis_off()
    ax.add_patch(Rectangle((x_lo, belt_lo), x_hi - x_lo, belt_hi - belt_lo, facecolor="#e6e1d3",
                           edgecolor="#8a8570", zorder=0))
    for y in (scene.belt_y_min_mm, scene.belt_y_max_mm):
        ax.plot([x_lo, x_hi], [y, y], color="#b8b29c", lw=0.5, ls=":", zorder=1)
    n_marks = int(math.ceil((x_hi - x_lo) / BELT_MARK_PITCH_MM)) + 1
    marks = LineCollection(np.zeros((n_marks, 2, 2)), colors="#c9c2a8", linewidths=0.8, zorder=1)
    ax.add_collection(marks)
    for r in range(n_robots):  # K robots: the static outlines
        c = ROBOT_COLORS[r % len(ROBOT_COLORS)]
        b = float(track.base_x_mm[r])
        ax.add_patch(Rectangle((b + scene.x_min_mm, scene.y_min_mm), scene.x_max_mm - scene.x_min_mm,
                               scene.y_max_mm - scene.y_min_mm, fill=False, edgecolor=c, lw=1.0, ls="--",
                               zorder=2))
        sl = track.slots_xy_mm[r]
        lo, hi = sl.min(axis=0) - 0.5 * pitch, sl.max(axis=0) + 0.5 * pitch
        ax.add_patch(Rectangle(tuple(lo), *(hi - lo), facecolor="#f4efe4", edgecolor=c, lw=1.2, zorder=2))
    slots = track.slots_xy_mm.reshape(-1, 2)
    ax.add_collection(EllipseCollection(
        np.full(len(slots), scene.item_diameter_mm), np.full(len(slots), scene.item_diameter_mm),
        np.zeros(len(slots)), units="xy", offsets=slots, offset_transform=ax.transData,
        facecolors="none", edgecolors="#c8c0ad", linewidths=0.5, zorder=3))
    n = len(track.item)
    dia = max(scene.item_diameter_mm, 1e-3)
    items = EllipseCollection(np.full(n, dia), np.full(n, dia), np.zeros(n), units="xy",
                              offsets=np.zeros((n, 2)), offset_transform=ax.transData, zorder=4,
                              edgecolors="none")
    ax.add_collection(items)
    grip = ax.scatter(track.start_xy_mm[:, 0], track.start_xy_mm[:, 1], marker="P", s=90, zorder=6,
                      c=[ROBOT_COLORS[r % len(ROBOT_COLORS)] for r in range(n_robots)], edgecolors="k",
                      linewidths=0.6)
    clock = fig.text(0.01, 1.0 - 0.16 / FIG_HEIGHT_IN, "", va="center", ha="left", fontsize=8,
                     family="monospace")
    box_y = float(track.slots_xy_mm[..., 1].max()) + 0.6 * pitch
    box_text = [ax.text(float(track.slots_xy_mm[r, :, 0].mean()), box_y, "", ha="center", va="bottom",
                        fontsize=7, color=ROBOT_COLORS[r % len(ROBOT_COLORS)], zorder=7)
                for r in range(n_robots)]
    handles = [Line2D([], [], ls="", marker="o", color=BELT_ITEM_COLOR, label="on the belt")]
    handles += [Line2D([], [], ls="", marker="o", color=ROBOT_COLORS[r % len(ROBOT_COLORS)],
                       label=f"robot {r}") for r in range(n_robots)]
    present = sorted(set(track.cause[track.cause >= 0].tolist()))
    handles += [Line2D([], [], ls="", marker="o", color=CAUSE_COLORS[CAUSES[c]], label=f"lost: {CAUSES[c]}")
                for c in present]
    fig.legend(handles=handles, loc="center left", bbox_to_anchor=(0.0, 1.0 - 0.42 / FIG_HEIGHT_IN), fontsize=6,
               ncol=min(len(handles), 6), frameon=False, handletextpad=0.2, columnspacing=0.8)
    return fig, {"marks": marks, "items": items, "grip": grip, "clock": clock, "box_text": box_text,
                 "x_range": (x_lo, x_hi), "belt": (belt_lo, belt_hi), "n_marks": n_marks}


def _draw(art: dict, st: dict, track: Track, n_slots: int, decimals: int) -> None:
    t = st["t_s"]
    x_lo, _ = art["x_range"]
    belt_lo, belt_hi = art["belt"]
    phase = (-track.speed_mm_s * t) % BELT_MARK_PITCH_MM
    xs = x_lo + phase + BELT_MARK_PITCH_MM * np.arange(art["n_marks"])
    seg = np.stack([np.stack([xs, np.full_like(xs, belt_lo)], -1), np.stack([xs, np.full_like(xs, belt_hi)], -1)], 1)
    art["marks"].set_segments(seg)
    xy = np.where(np.isfinite(st["item_xy_mm"]), st["item_xy_mm"], -1e9)  # gone: far off the axes
    art["items"].set_offsets(xy)
    art["items"].set_facecolor(st["item_rgba"])
    art["grip"].set_offsets(st["gripper_xy_mm"])
    art["clock"].set_text(f"t = {t:.{decimals}f} s   placed {st['placed']}   lost {st['lost']}")
    for r, txt in enumerate(art["box_text"]):  # K robots
        b = int(st["box_beat"][r])
        txt.set_text(f"robot {r}: box {b}, {int(st['box_fill'][r])}/{n_slots}" if b >= 0 else f"robot {r}")


def animate(events: pd.DataFrame, scene: Scene, out, *, fps: float = 20, speed_up: float = 5.0,
            t0: float | None = None, t1: float | None = None, base_x_mm=None, speed_mm_s: float | None = None,
            dpi: int = 80, names: dict[str, str] = API_NAMES) -> dict[str, Any]:
    """Draw a run from its event log into a GIF (Pillow) or an MP4 (ffmpeg).

    Args:
        events: an event log (``docs/formats.md#event-log``; a ``robot`` column for a line).
        scene: the log's scene.
        out: ``.gif`` or ``.mp4`` path (written atomically).
        fps: frames per second of the animation, in (0, 120].
        speed_up: seconds of the run per second of animation, > 0 (frames every
            ``speed_up / fps`` s of the run's clock).
        t0, t1: the run's clock interval drawn, s (default: the log's first and last time).
        base_x_mm: (K,) robot base shifts, mm (None: inferred from the picked rows).
        speed_mm_s: belt speed, mm/s (None: the scene's ``belt_speed_mm_s``).
        dpi: dots per inch (the figure is 4.2 in high), in [10, 600].
        names: option names for messages (:data:`API_NAMES` or :data:`CLI_NAMES`).
    Returns:
        ``{"path", "frames", "t0_s", "t1_s", "frame_dt_s", "robots", "base_x_mm", "items"}``.
    Raises:
        ValueError: a bad option or log (:func:`check_options`, :func:`prepare`), before drawing.
    """
    out = check_options(out, fps=fps, speed_up=speed_up, t0=t0, t1=t1, dpi=dpi, names=names)
    track = prepare(events, scene, base_x_mm, speed_mm_s, names)
    times = _interval(track, t0, t1, fps, speed_up, names)
    if out.suffix.lower() == ".gif":  # Pillow holds every frame (1 byte a pixel) until it writes the file
        frame_bytes = round(_extent(track, scene)["width_in"] * dpi) * round(FIG_HEIGHT_IN * dpi)
        if len(times) * frame_bytes > GIF_MAX_BYTES:
            raise ValueError(f"{names['speed_up']}: {len(times)} GIF frames of {frame_bytes / 1e6:.2g} MB "
                             f"exceed {GIF_MAX_BYTES / 2**30:g} GiB; raise {names['speed_up']}, lower "
                             f"{names['fps']} or {names['dpi']}, narrow [{names['t0']}, {names['t1']}] or write "
                             f"an .mp4")
    dt = speed_up / fps
    decimals = max(2, int(math.ceil(-math.log10(dt))) + 1)  # the clock text changes every frame
    fig, art = _build_figure(track, scene, dpi)
    n_slots = track.slots_xy_mm.shape[1]
    writer = _PaletteGifWriter(fps=fps) if out.suffix.lower() == ".gif" else FFMpegWriter(fps=fps)
    with tempfile.TemporaryDirectory(prefix="deltasort-animate-") as tmp:
        # the writers want a file name: render there, then install it atomically
        draft = Path(tmp) / f"draft{out.suffix.lower()}"
        with writer.saving(fig, str(draft), dpi):
            for t in times:  # one frame at a time; each frame is vectorised over items and robots
                _draw(art, _state(track, scene, float(t)), track, n_slots, decimals)
                writer.grab_frame()
        with open(draft, "rb") as src:
            atomic_write(out, lambda fh: shutil.copyfileobj(src, fh))
    return {"path": str(out), "frames": int(len(times)), "t0_s": float(times[0]), "t1_s": float(times[-1]),
            "frame_dt_s": dt, "robots": int(len(track.base_x_mm)), "base_x_mm": track.base_x_mm.tolist(),
            "items": int(len(track.item))}
