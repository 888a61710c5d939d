"""The independent event-by-event reference of a line of K robots on one belt (``docs/line.md``).

Plain Python floats in float64, obvious loops, no JAX: it checks the line engine the way
:mod:`.reference` checks the one-robot engine, and imports nothing of
:mod:`deltasort_jax.engine` or :mod:`deltasort_jax.model.motion`. The physics are
:mod:`.physics` (eq. 9 solved by bracketing through :func:`.reference.solve_intercept`; an
item is reachable iff the solved pick point lies past ``x_min`` in the robot's frame); the
scope ``beat`` runs :func:`.reference.simulate_beat_reference` itself.

Frames: every input and output position is in the global belt frame (mm, items move in -x at
``v``; an item is where it is at t = 0). Robot r sits at ``b_r = base_x_mm[r]``; its physics
are evaluated in its own frame, ``x_local = x - b_r`` (computed once per item and robot, the
same subtraction the beat scope applies to a beat), then shifted back by ``+ b_r``.

**Scope beat.** Beats in order; beat k goes to the robot with the least clock ``t_r`` (ties:
upstream first), which fills one box with it exactly as one robot in continuous mode
(:func:`.reference.simulate_beat_reference`, from ``t_r`` and ``p_r``, in its frame); then
``t_r`` = the beat's end + ``box_change_s``. The sharing rule is ignored
(``LineRefResult.sharing_ignored``). A lost item of a beat keeps the loss time of the
one-robot reference (``min(t_cross, t_decision)``, or the beat's end).

**Scope window**, the decision loop of ``docs/line.md``, read as follows where the text
leaves a choice:

* The robot with the least clock decides (ties: the lowest index). Candidates: items not
  taken, that its rule permits, entered (``x_local - v t <= x_max``, or ``t`` at or past the
  item's entry time ``(x_local - x_max) / v``, so that an item waited for is inside whatever the
  rounding) and reachable (the pick point of eq. 9 from ``p_r`` has ``x_local > x_min``).
* Policies (``fs``, ``greedy_nc``, ``greedy``, ``order``) score positions at the decision time in
  the robot's frame, with the box's next slot; least cost wins, ties the lowest item index.
* Without a candidate the robot waits where it is until the first item that is not taken, that
  its rule permits *statically* (see below) and that has not entered yet, enters its window
  (its clock jumps there), and is back in the decision loop; with no such item it is finished
  (clock ``inf``). ``let_pass`` and ``even_flow`` permit every item statically: a robot wakes
  at every later entry of an untaken item.
* Static permissions: ``free``, ``let_pass``, ``even_flow``: every item; ``every_nth``: owner
  ``i mod K`` only, with ``fallback`` owner ``<= r``; ``quota``: owner ``<= r`` (the owner, then
  the robots downstream), owners by the largest-deficit counter in float64, ties upstream;
  ``lanes``: ``lanes[r-1] <= y < lanes[r]``.
* A full box (``items_per_box`` picks) adds ``box_change_s`` to the robot's clock after the last
  place dwell; its position stays at the last slot; the next box fills the slots from the first.
* ``let_pass`` (robots r < K - 1): candidate i is left when ``flip > max(t, t_{r+1})`` with
  ``flip = leave - (ahead + 1) c``, ``leave = (x_local_{r+1}(i) - x_min) / v`` (when i crosses
  robot r + 1's ``x_min``), ``t_{r+1}`` robot r + 1's clock as it stands (``inf`` once finished:
  then nothing is left), ``c = pick_cycle_s`` and ``ahead`` the items j < i not taken with
  ``x_local_{r+1}(j) - v t > x_min``: robot r + 1 can still make ``ahead + 1`` picks before i
  leaves. A robot whose candidates were all left waits until the earlier of the next entry and
  the earliest ``flip`` of the items it left. On a static belt (v = 0) nothing is left.
* ``even_flow`` (robots r < K - 1): the candidate of least ``2 g_prev g_next`` wins, the gaps
  from the item to the nearest untaken items *inside robot r's window* at the decision time
  (entered, not past ``x_min``) before and after it in x order; where there is none, its
  distance to the window's edge (``x - x_min`` downstream, ``x_max - x`` upstream); ties by the
  robot's policy cost, then the lowest index.
* An item no robot takes is lost (cause ``passed``) when it crosses ``x_min + b`` of its *loss
  robot*: the owner for ``every_nth`` without fallback and ``lanes``, else the last robot;
  ``max(0, that time)`` (an item that starts past its owner's window is lost at t = 0). On a
  static belt it is lost when its loss robot finishes.

Outputs are in the input's item order (the beat scope flattened beat-major, item ``k N + j``).
For a lost item ``miss_robot`` is its beat's robot (scope beat) or its loss robot (scope
window), and ``miss_box`` that robot's box: the beat's box, or (scope window) the box of the
robot's first pick decided after the loss time, or of its last pick if none follows (0 if it
picked nothing). :func:`line_events_reference` writes them as the ``robot`` and ``beat`` of the
item's ``missed`` row.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import numpy as np
import pandas as pd

from ..model.scene import Scene
from .physics import (
    bow_length_scalar,
    cross_time,
    entry_time,
    move_duration_scalar,
    move_time_scalar,
    risk_f_scalar,
)
from .reference import POLICIES, RefParams, simulate_beat_reference, solve_intercept

LINE_SCOPES = ("beat", "window")
SHARING_RULES = ("free", "every_nth", "quota", "lanes", "let_pass", "even_flow")
LOSS_CAUSE = "passed"
# section 3's columns (deltasort_jax.engine.events.EVENT_COLUMNS, written out: the reference
# imports nothing of the engine) and the line's robot column
LINE_EVENT_COLUMNS = (
    "beat", "slot", "item", "status", "t_start_s", "t_pick_s", "pick_x_mm", "pick_y_mm",
    "t_place_s", "place_x_mm", "place_y_mm", "pick_path_mm", "place_path_mm", "policy", "order", "cause",
    "robot",
)
QUOTA_SUM_TOL = 1e-6


# ---------------------------------------------------------------------------------
# results
# ---------------------------------------------------------------------------------
@dataclasses.dataclass
class LineRefResult:
    """One line run. Per item (n,) arrays in the input's item order (scope beat: (B, N)
    flattened beat-major); per robot (K,) arrays. Times s, positions mm (global frame).

    Fields:
        robot: (n,) int, the robot that took the item, -1 if lost.
        box, slot: (n,) int, its box number (per robot, from 0) and slot index, -1 if lost.
        t_start, t_pick, t_place: (n,) decision, pick and place times (NaN if lost).
        pick_x, pick_y, place_x, place_y: (n,) pick and place points (NaN if lost).
        pick_path, place_path: (n,) bow path lengths of the two moves (NaN if lost).
        lost_t: (n,) loss time (inf if picked).
        cause: (n,) str, ``""`` or ``"passed"``.
        miss_robot, miss_box: (n,) int, the robot and box a lost item is reported under
            (module docstring), -1 if picked.
        t_end: (K,) end of each robot's last place dwell (0 if it picked nothing).
        busy_s: (K,) sum over its picks of ``t_place + place_dwell_s - t_start``.
        beat_robot: (B,) int, the robot each beat went to (scope beat; empty for window).
        beat_t0: (B,) when each beat's box started (its robot's clock), s (empty for window).
        base_x_mm: (K,) the robots' shifts.
        policies: one policy name per robot.
        scope, sharing: as run; ``sharing_ignored`` is True in scope beat.
        items_per_box: slots per box.
    """

    robot: np.ndarray
    box: np.ndarray
    slot: np.ndarray
    t_start: np.ndarray
    t_pick: np.ndarray
    pick_x: np.ndarray
    pick_y: np.ndarray
    t_place: np.ndarray
    place_x: np.ndarray
    place_y: np.ndarray
    pick_path: np.ndarray
    place_path: np.ndarray
    lost_t: np.ndarray
    cause: np.ndarray
    miss_robot: np.ndarray
    miss_box: np.ndarray
    t_end: np.ndarray
    busy_s: np.ndarray
    beat_robot: np.ndarray
    beat_t0: np.ndarray
    base_x_mm: np.ndarray
    policies: tuple[str, ...]
    scope: str
    sharing: str
    sharing_ignored: bool
    items_per_box: int

    @property
    def n_robots(self) -> int:
        return len(self.base_x_mm)

    @property
    def items(self) -> int:
        return len(self.robot)

    @property
    def picked(self) -> int:
        return int((self.robot >= 0).sum())

    @property
    def missed(self) -> int:
        return int((self.robot < 0).sum())

    @property
    def picked_per_robot(self) -> np.ndarray:
        """(K,) items each robot took."""
        return np.bincount(self.robot[self.robot >= 0], minlength=self.n_robots)

    @property
    def missed_by_cause(self) -> dict[str, int]:
        causes, counts = np.unique(self.cause[self.robot < 0], return_counts=True)
        return {str(c): int(k) for c, k in zip(causes, counts, strict=True)}

    @property
    def total_time_s(self) -> float:
        """The last robot's last place dwell end, or the last loss if later."""
        lost = self.lost_t[np.isfinite(self.lost_t)]
        return float(max(self.t_end.max(initial=0.0), lost.max(initial=0.0)))

    @property
    def utilisation_per_robot(self) -> np.ndarray:
        """(K,) busy time / total time (0 where the total time is 0)."""
        total = self.total_time_s
        return self.busy_s / total if total > 0 else np.zeros_like(self.busy_s)

    @property
    def throughput_items_per_min(self) -> float:
        total = self.total_time_s
        return 60.0 * self.picked / total if total > 0 else 0.0


# ---------------------------------------------------------------------------------
# input checks: ValueError naming the parameter, before anything runs
# ---------------------------------------------------------------------------------
def _check_base(base_x_mm, p: RefParams, allow_overlap: bool) -> list[float]:
    base = np.asarray(base_x_mm, dtype=np.float64)
    if base.ndim != 1 or base.size < 1:
        raise ValueError(f"base_x_mm must be a list of K >= 1 robot positions, got shape {base.shape}")
    if not np.all(np.isfinite(base)):
        raise ValueError(f"base_x_mm must be finite, got {base.tolist()}")
    if np.any(np.diff(base) >= 0):
        raise ValueError(f"base_x_mm must decrease strictly (robot 0 most upstream), got {base.tolist()}")
    length = p.x_max_mm - p.x_min_mm
    if not allow_overlap and np.any(-np.diff(base) < length):
        raise ValueError(f"base_x_mm: spacing must be >= the workspace length {length} mm "
                         f"(or allow_overlap = true), got {base.tolist()}")
    return base.tolist()


def _check_policies(policies, k: int) -> tuple[str, ...]:
    pols = (policies,) if isinstance(policies, str) else tuple(policies)
    if len(pols) not in (1, k):
        raise ValueError(f"policies must have 1 or K = {k} entries, got {len(pols)}")
    for pol in pols:
        if pol not in POLICIES:
            raise ValueError(f"policies: each must be one of {POLICIES}, got {pol!r}")
    return pols * k if len(pols) == 1 else pols


def _check_quota(quota, k: int) -> list[float]:
    if quota is None:
        raise ValueError("quota: sharing 'quota' needs K shares q_r >= 0 summing to 1")
    q = np.asarray(quota, dtype=np.float64)
    if q.shape != (k,):
        raise ValueError(f"quota must have K = {k} entries, got shape {q.shape}")
    if not np.all(np.isfinite(q)) or np.any(q < 0):
        raise ValueError(f"quota: shares must be finite and >= 0, got {q.tolist()}")
    if abs(q.sum() - 1.0) > QUOTA_SUM_TOL:
        raise ValueError(f"quota: shares must sum to 1 (within {QUOTA_SUM_TOL}), got sum {q.sum()}")
    return q.tolist()


def _check_lanes(lanes_y_mm, k: int, scene: Scene | None) -> list[float]:
    if lanes_y_mm is None:
        raise ValueError(f"lanes_y_mm: sharing 'lanes' needs K - 1 = {k - 1} increasing y boundaries")
    lanes = np.asarray(lanes_y_mm, dtype=np.float64).reshape(-1)
    if lanes.shape != (k - 1,):
        raise ValueError(f"lanes_y_mm must have K - 1 = {k - 1} entries, got {lanes.size}")
    if not np.all(np.isfinite(lanes)) or np.any(np.diff(lanes) <= 0):
        raise ValueError(f"lanes_y_mm must be finite and strictly increasing, got {lanes.tolist()}")
    if scene is not None and lanes.size and not (
        scene.belt_y_min_mm < lanes[0] and lanes[-1] < scene.belt_y_max_mm
    ):
        raise ValueError(f"lanes_y_mm must lie inside the item band ({scene.belt_y_min_mm}, "
                         f"{scene.belt_y_max_mm}) mm, got {lanes.tolist()}")
    return lanes.tolist()


def _nonneg(name: str, value: float) -> float:
    value = float(value)
    if not (math.isfinite(value) and value >= 0):
        raise ValueError(f"{name} must be a finite number >= 0, got {value}")
    return value


# ---------------------------------------------------------------------------------
# the pieces
# ---------------------------------------------------------------------------------
def default_pick_cycle_s(params: Any, belt_y_min_mm: float, belt_y_max_mm: float, box_center_xy_mm) -> float:
    """The scene's estimate of one pick cycle (``docs/line.md``, ``let_pass``), s.

    The pick move from the box centre to the item band's centre line at x = 0 (a static
    point), the place move back, and both dwells: ``2 T(S(d)) + pick_dwell_s + place_dwell_s``
    with ``d = |(0, (y_min + y_max) / 2) - box_center|``.

    Args:
        params: :class:`deltasort_jax.model.scene.Params` (unbatched) or :class:`RefParams`.
        belt_y_min_mm, belt_y_max_mm: the item band, mm (min < max).
        box_center_xy_mm: (2,) the box centre in the robot's frame, mm.
    Returns:
        The cycle time, s (> 0).
    """
    p = RefParams.from_params(params)
    y_lo, y_hi = float(belt_y_min_mm), float(belt_y_max_mm)
    if not (math.isfinite(y_lo) and math.isfinite(y_hi) and y_lo < y_hi):
        raise ValueError(f"belt_y_min_mm must be < belt_y_max_mm (finite), got {y_lo}, {y_hi}")
    bx, by = (float(a) for a in np.asarray(box_center_xy_mm, dtype=np.float64).reshape(2))
    d = math.hypot(0.0 - bx, 0.5 * (y_lo + y_hi) - by)
    return 2.0 * move_duration_scalar(d, p.law) + p.pick_dwell_s + p.place_dwell_s


def quota_owners(quota, n_items: int) -> np.ndarray:
    """Owners of items 0..n-1 (x order) by the largest-deficit counter: item i goes to
    ``argmax_r (q_r (i + 1) - a_r)`` (float64, ties upstream), ``a_r`` r's assignments so far.

    Args:
        quota: (K,) shares, >= 0, summing to 1.
        n_items: number of items.
    Returns:
        (n_items,) int owners.
    """
    q = [float(a) for a in quota]
    assigned = [0] * len(q)
    owners = np.empty(n_items, dtype=np.int64)
    for i in range(n_items):
        best, best_score = 0, -math.inf
        for r, share in enumerate(q):
            score = share * (i + 1) - assigned[r]
            if score > best_score:
                best, best_score = r, score
        owners[i] = best
        assigned[best] += 1
    return owners


def _policy_cost(policy: str, x: float, y: float, robot, slot, p: RefParams, prio: float) -> float:
    """The one-robot reference's policy costs (positions at the decision time, robot frame)."""
    if policy == "fs":
        return x
    if policy == "order":
        return prio
    d1 = math.hypot(x - robot[0], y - robot[1])
    d2 = math.hypot(x - slot[0], y - slot[1])
    cost = bow_length_scalar(d1, p.h_mm, p.corner_radius_mm) + bow_length_scalar(d2, p.h_mm, p.corner_radius_mm)
    if policy == "greedy":
        cost -= p.lam * risk_f_scalar(x, p.x_min_mm, p.f_unit_mm, p.f_offset)  # eq. 11
    return cost


def _empty_out(n: int) -> dict[str, np.ndarray]:
    out = {name: np.full(n, np.nan) for name in (
        "t_start", "t_pick", "pick_x", "pick_y", "t_place", "place_x", "place_y", "pick_path", "place_path")}
    for name in ("robot", "box", "slot", "miss_robot", "miss_box"):
        out[name] = np.full(n, -1, dtype=np.int64)
    out["lost_t"] = np.full(n, np.inf)
    out["cause"] = np.full(n, "", dtype=object)
    return out


# ---------------------------------------------------------------------------------
# scope beat
# ---------------------------------------------------------------------------------
def _simulate_beats(layout: np.ndarray, p: RefParams, base: list[float], pols, box_change: float, prio):
    n_beats, n, _ = layout.shape
    k = len(base)
    out = _empty_out(n_beats * n)
    clock, pos, boxes = [0.0] * k, [p.start_xy_mm] * k, [0] * k
    t_end, busy = [0.0] * k, [0.0] * k
    beat_robot = np.empty(n_beats, dtype=np.int64)
    beat_t0 = np.empty(n_beats)
    for b in range(n_beats):
        r = min(range(k), key=lambda s: (clock[s], s))
        local = layout[b] - np.array([base[r], 0.0])
        res = simulate_beat_reference(local, p, pols[r], clock[r], pos[r], prio[b])
        for s in range(n):
            j = int(res.item[s])
            if j < 0:
                continue
            g = b * n + j
            out["robot"][g], out["box"][g], out["slot"][g] = r, boxes[r], s
            for name in ("t_start", "t_pick", "t_place", "pick_path", "place_path"):
                out[name][g] = getattr(res, name)[s]
            out["pick_x"][g], out["pick_y"][g] = res.pick_xy[s, 0] + base[r], res.pick_xy[s, 1]
            out["place_x"][g], out["place_y"][g] = res.place_xy[s, 0] + base[r], res.place_xy[s, 1]
            t_end[r] = res.t_place[s] + p.place_dwell_s
            busy[r] += t_end[r] - res.t_start[s]
        for j in np.flatnonzero(np.isfinite(res.lost_t)):
            g = b * n + int(j)
            out["lost_t"][g], out["cause"][g] = res.lost_t[j], LOSS_CAUSE
            out["miss_robot"][g], out["miss_box"][g] = r, boxes[r]
        beat_robot[b], beat_t0[b] = r, clock[r]
        clock[r] = res.t_end_s + box_change
        pos[r] = (float(res.robot_xy[0]), float(res.robot_xy[1]))
        boxes[r] += 1
    return out, t_end, busy, beat_robot, beat_t0


# ---------------------------------------------------------------------------------
# scope window
# ---------------------------------------------------------------------------------
def _static_rule(rule: str, k: int, items: np.ndarray, fallback: bool, quota, lanes):
    """(K, T) bool permissions and (T,) loss robots of the static part of a rule."""
    t_n = items.shape[0]
    robots = np.arange(k)[:, None]
    last = np.full(t_n, k - 1, dtype=np.int64)
    if rule == "every_nth":
        owner = np.arange(t_n) % k
        if fallback:
            return owner[None, :] <= robots, last
        return owner[None, :] == robots, owner
    if rule == "quota":
        owner = quota_owners(quota, t_n)
        return owner[None, :] <= robots, last
    if rule == "lanes":
        owner = np.searchsorted(np.asarray(lanes, dtype=np.float64), items[:, 1], side="right")
        return owner[None, :] == robots, owner.astype(np.int64)
    return np.ones((k, t_n), dtype=bool), last


def _simulate_window(items: np.ndarray, p: RefParams, base: list[float], pols, rule: str, fallback: bool,
                     quota, lanes, box_change: float, cycle: float | None, prio, ipb: int):
    t_n, k = items.shape[0], len(base)
    v, x_min, x_max = p.belt_speed_mm_s, p.x_min_mm, p.x_max_mm
    y0 = items[:, 1].tolist()
    x0 = items[:, 0].tolist()
    xl = [(items[:, 0] - base[r]).tolist() for r in range(k)]  # x at t = 0 in robot r's frame
    entry = [entry_time(np.asarray(xl[r]), v, x_max).tolist() for r in range(k)]
    cross = [cross_time(np.asarray(xl[r]), v, x_min).tolist() for r in range(k)]
    perm, loss_robot = _static_rule(rule, k, items, fallback, quota, lanes)
    perm = perm.tolist()
    slots = p.slots_mm[:ipb]

    out = _empty_out(t_n)
    clock, pos, n_picks = [0.0] * k, [p.start_xy_mm] * k, [0] * k
    t_finish = [math.inf] * k
    t_end, busy = [0.0] * k, [0.0] * k
    taken = [False] * t_n

    def entered(r: int, i: int, t: float) -> bool:
        return xl[r][i] - v * t <= x_max or t >= entry[r][i]

    def flip_time(r: int, i: int, t: float) -> float:
        """let_pass: item i is left to robot r + 1 while t is before this time (-inf: not left):
        ``leave - (ahead + 1) c``, where robot r + 1 can still make ahead + 1 picks."""
        if v == 0.0 or not math.isfinite(clock[r + 1]):
            return -math.inf
        leave = (xl[r + 1][i] - x_min) / v
        ahead = sum(1 for j in range(i) if not taken[j] and xl[r + 1][j] - v * t > x_min)
        return leave - (ahead + 1) * cycle

    def left_downstream(r: int, i: int, t: float) -> bool:
        """let_pass: robot r leaves item i to robot r + 1."""
        return flip_time(r, i, t) > max(t, clock[r + 1])

    def flow_cost(r: int, i: int, t: float) -> float:
        """even_flow: 2 g_prev g_next, the gaps to the nearest untaken items inside robot r's
        window at t before and after item i in x order (the window's edges where there is none)."""
        def inside(j: int) -> bool:
            return not taken[j] and entered(r, j, t) and xl[r][j] - v * t > x_min

        prev = next((j for j in range(i - 1, -1, -1) if inside(j)), None)
        nxt = next((j for j in range(i + 1, t_n) if inside(j)), None)
        x_i = xl[r][i] - v * t
        g_prev = x_i - x_min if prev is None else x0[i] - x0[prev]
        g_next = x_max - x_i if nxt is None else x0[nxt] - x0[i]
        return 2.0 * g_prev * g_next

    while True:
        r = min(range(k), key=lambda s: (clock[s], s))
        t = clock[r]
        if not math.isfinite(t):
            break
        cands: dict[int, float] = {}
        for i in range(t_n):
            if taken[i] or not perm[r][i] or not entered(r, i, t):
                continue
            x_now = xl[r][i] - v * t
            if x_now <= x_min:
                continue  # past the window: the pick point would be too
            tau = solve_intercept(pos[r], (x_now, y0[i]), p)
            if x_now - v * tau > x_min:
                cands[i] = tau
        upstream = r < k - 1
        flips = []
        if rule == "let_pass" and upstream:
            flips = [flip_time(r, i, t) for i in cands if left_downstream(r, i, t)]
            cands = {i: tau for i, tau in cands.items() if not left_downstream(r, i, t)}
        if not cands:
            # wait for the next item to enter, or (let_pass) until a left item is no longer left
            waits = [entry[r][i] for i in range(t_n) if not taken[i] and perm[r][i] and not entered(r, i, t)]
            clock[r] = min(waits + flips, default=math.inf)
            if not math.isfinite(clock[r]):
                t_finish[r] = t
            continue

        slot_i = n_picks[r] % ipb
        slot = slots[slot_i]
        best, best_key = -1, None
        for i in sorted(cands):
            cost = _policy_cost(pols[r], xl[r][i] - v * t, y0[i], pos[r], slot, p, prio[i])
            key = (flow_cost(r, i, t), cost) if (rule == "even_flow" and upstream) else (cost,)
            if best_key is None or key < best_key:
                best, best_key = i, key
        i = best
        t_pick = t + cands[i]
        pick = (xl[r][i] - v * t_pick, y0[i])
        s1 = bow_length_scalar(math.hypot(pick[0] - pos[r][0], pick[1] - pos[r][1]), p.h_mm, p.corner_radius_mm)
        s2 = bow_length_scalar(math.hypot(slot[0] - pick[0], slot[1] - pick[1]), p.h_mm, p.corner_radius_mm)
        t_place = t_pick + p.pick_dwell_s + move_time_scalar(s2, p.v_max_mm_s, p.a_max_mm_s2)
        out["robot"][i], out["box"][i], out["slot"][i] = r, n_picks[r] // ipb, slot_i
        out["t_start"][i], out["t_pick"][i], out["t_place"][i] = t, t_pick, t_place
        out["pick_x"][i], out["pick_y"][i] = pick[0] + base[r], pick[1]
        out["place_x"][i], out["place_y"][i] = slot[0] + base[r], slot[1]
        out["pick_path"][i], out["place_path"][i] = s1, s2
        taken[i] = True
        n_picks[r] += 1
        t_end[r] = t_place + p.place_dwell_s
        busy[r] += t_end[r] - t
        clock[r] = t_end[r] + (box_change if n_picks[r] % ipb == 0 else 0.0)
        pos[r] = slot

    starts = [np.sort(out["t_start"][out["robot"] == r]) for r in range(k)]
    for i in range(t_n):
        if taken[i]:
            continue
        lr = int(loss_robot[i])
        lost = max(cross[lr][i], 0.0) if v > 0 else t_finish[lr]
        out["lost_t"][i], out["cause"][i], out["miss_robot"][i] = lost, LOSS_CAUSE, lr
        n_r = len(starts[lr])
        after = int(np.searchsorted(starts[lr], lost, side="right"))  # picks decided at or before
        out["miss_box"][i] = max(min(after, n_r - 1), 0) // ipb
    return out, t_end, busy


# ---------------------------------------------------------------------------------
# the entry point
# ---------------------------------------------------------------------------------
def simulate_line_reference(
    items_xy,
    params: Any,
    *,
    base_x_mm,
    scope: str,
    sharing: str = "free",
    fallback: bool = False,
    quota=None,
    lanes_y_mm=None,
    box_change_s: float = 0.0,
    pick_cycle_s: float | None = None,
    policies=("greedy",),
    priority=None,
    items_per_box: int | None = None,
    allow_overlap: bool = False,
    scene: Scene | None = None,
) -> LineRefResult:
    """Simulate a line of K robots event by event (module docstring; ``docs/line.md``).

    Args:
        items_xy: scope ``beat``: (B, N, 2) the beats; scope ``window``: (T, 2) the items
            sorted by x ascending. Global frame, positions at t = 0, mm.
        params: unbatched :class:`deltasort_jax.model.scene.Params` or :class:`RefParams`;
            ``slots_mm`` (M, 2) the box slots in fill order in the robot's frame.
        base_x_mm: (K,) robot shifts, mm, strictly decreasing (robot 0 most upstream).
        scope: ``beat`` or ``window``.
        sharing: one of :data:`SHARING_RULES` (scope window; ignored in scope beat).
        fallback: ``every_nth``: a robot may take the items of upstream owners.
        quota: (K,) shares >= 0 summing to 1 (``quota``).
        lanes_y_mm: (K - 1,) strictly increasing y boundaries, mm (``lanes``).
        box_change_s: added to a robot's clock when its box is full, s (>= 0).
        pick_cycle_s: ``let_pass``'s cycle estimate c, s (> 0); default
            :func:`default_pick_cycle_s` of ``scene``'s band and box centre.
        policies: one name of :data:`.reference.POLICIES` per robot, or one for all.
        priority: ranks for the ``order`` policy: (B, N) (beat) or (T,) (window).
        items_per_box: slots per box, 1..M (default M); scope beat needs N.
        allow_overlap: allow windows that overlap (spacing < x_max - x_min).
        scene: for the defaults that ``params`` lacks (the item band and box centre of
            ``pick_cycle_s``) and for checking ``lanes_y_mm`` against the item band.
    Returns:
        :class:`LineRefResult`.
    Raises:
        ValueError: naming the parameter and its allowed values.
    """
    if scope not in LINE_SCOPES:
        raise ValueError(f"scope must be one of {LINE_SCOPES}, got {scope!r}")
    if sharing not in SHARING_RULES:
        raise ValueError(f"sharing must be one of {SHARING_RULES}, got {sharing!r}")
    p = RefParams.from_params(params)
    base = _check_base(base_x_mm, p, allow_overlap)
    k = len(base)
    pols = _check_policies(policies, k)
    box_change = _nonneg("box_change_s", box_change_s)
    m = len(p.slots_mm)
    ipb = m if items_per_box is None else int(items_per_box)
    if not 1 <= ipb <= m:
        raise ValueError(f"items_per_box must be in [1, {m}] (the number of slots), got {items_per_box}")
    items = np.asarray(items_xy, dtype=np.float64)
    if not np.all(np.isfinite(items)):
        raise ValueError("items_xy must be finite")

    if scope == "beat":
        if items.ndim != 3 or items.shape[2] != 2:
            raise ValueError(f"items_xy must have shape (beats, items_per_beat, 2) in scope beat, got {items.shape}")
        n_beats, n, _ = items.shape
        if ipb != n:
            raise ValueError(f"items_per_box must equal the items per beat ({n}) in scope beat, got {ipb}")
        prio = np.broadcast_to(np.arange(n), (n_beats, n)) if priority is None else np.asarray(priority)
        if prio.shape != (n_beats, n):
            raise ValueError(f"priority must have shape {(n_beats, n)} in scope beat, got {prio.shape}")
        pb = dataclasses.replace(p, slots_mm=p.slots_mm[:ipb])
        out, t_end, busy, beat_robot, beat_t0 = _simulate_beats(items, pb, base, pols, box_change, prio)
        sharing_ignored = True
    else:
        if items.ndim != 2 or items.shape[1] != 2:
            raise ValueError(f"items_xy must have shape (items, 2) in scope window, got {items.shape}")
        if np.any(np.diff(items[:, 0]) < 0):
            raise ValueError("items_xy must be sorted by x ascending in scope window")
        if items.shape[0] and items[0, 0] <= p.x_min_mm + base[-1]:
            raise ValueError(f"items_xy: every item must start upstream of the last robot's window end "
                             f"x_min + base_x = {p.x_min_mm + base[-1]} mm, got x = {items[0, 0]}")
        t_n = items.shape[0]
        prio = np.arange(t_n) if priority is None else np.asarray(priority)
        if prio.shape != (t_n,):
            raise ValueError(f"priority must have shape {(t_n,)} in scope window, got {prio.shape}")
        q = _check_quota(quota, k) if sharing == "quota" else None
        lanes = _check_lanes(lanes_y_mm, k, scene) if sharing == "lanes" else None
        cycle = None
        if sharing == "let_pass":
            if pick_cycle_s is None:
                if scene is None:
                    raise ValueError("pick_cycle_s: let_pass needs pick_cycle_s, or scene for its default")
                cycle = default_pick_cycle_s(p, scene.belt_y_min_mm, scene.belt_y_max_mm, scene.box_center_xy_mm)
            else:
                cycle = float(pick_cycle_s)
                if not (math.isfinite(cycle) and cycle > 0):
                    raise ValueError(f"pick_cycle_s must be a finite number > 0, got {pick_cycle_s}")
        out, t_end, busy = _simulate_window(items, p, base, pols, sharing, bool(fallback), q, lanes,
                                            box_change, cycle, prio.tolist(), ipb)
        beat_robot, beat_t0 = np.zeros(0, dtype=np.int64), np.zeros(0)
        sharing_ignored = False
    out["cause"] = out["cause"].astype(str)
    return LineRefResult(
        **out, t_end=np.asarray(t_end), busy_s=np.asarray(busy), beat_robot=beat_robot, beat_t0=beat_t0,
        base_x_mm=np.asarray(base), policies=pols, scope=scope, sharing=sharing,
        sharing_ignored=sharing_ignored, items_per_box=ipb,
    )


# ---------------------------------------------------------------------------------
# the event log
# ---------------------------------------------------------------------------------
def line_events_reference(res: LineRefResult, order: str = "bottom_to_top") -> pd.DataFrame:
    """The event log of a line run: INTERFACES.md section 3's columns plus ``robot``.

    One ``picked`` row per taken item (``beat`` = the robot's box number) and one ``missed``
    row per lost item (``robot``, ``beat`` = its ``miss_robot``, ``miss_box``; ``slot`` and the
    pick and place fields empty; the loss time in ``t_pick_s``; cause ``passed``). ``item`` is
    the input's item index (scope beat: ``k N + j``). Rows in time order: the key is
    ``t_start_s`` of a picked row and the loss time of a missed row, ties by robot, box, then
    status (``missed`` first) and item. Scope beat: a missed row's key is held at its box's
    start (``beat_t0``) at the earliest (an item may be lost before its beat's box opens), so that
    with K = 1 the log is row for row that of ``simulate --mode continuous``.

    Args:
        res: :class:`LineRefResult`.
        order: the placement-order name written into every row.
    Returns:
        DataFrame with :data:`LINE_EVENT_COLUMNS`.
    """
    n = res.items
    idx = np.arange(n)
    pk = res.robot >= 0
    picked = pd.DataFrame({
        "beat": res.box[pk], "slot": res.slot[pk], "item": idx[pk], "status": "picked",
        "t_start_s": res.t_start[pk], "t_pick_s": res.t_pick[pk],
        "pick_x_mm": res.pick_x[pk], "pick_y_mm": res.pick_y[pk],
        "t_place_s": res.t_place[pk], "place_x_mm": res.place_x[pk], "place_y_mm": res.place_y[pk],
        "pick_path_mm": res.pick_path[pk], "place_path_mm": res.place_path[pk],
        "robot": res.robot[pk], "_key": res.t_start[pk],
    })
    ms = ~pk
    key = res.lost_t[ms]
    if res.scope == "beat" and ms.any():
        per_beat = n // len(res.beat_t0)
        key = np.maximum(key, res.beat_t0[idx[ms] // per_beat])
    missed = pd.DataFrame({
        "beat": res.miss_box[ms], "slot": pd.array([pd.NA] * int(ms.sum()), dtype="Int64"),
        "item": idx[ms], "status": "missed", "t_pick_s": res.lost_t[ms], "cause": res.cause[ms],
        "robot": res.miss_robot[ms], "_key": key,
    })
    frames = [f for f in (picked, missed) if len(f)]
    df = pd.concat(frames, ignore_index=True) if frames else picked
    df["slot"] = df["slot"].astype("Int64")
    df = df.sort_values(["_key", "robot", "beat", "status", "item"], kind="stable").drop(columns="_key")
    df["policy"] = np.asarray(res.policies, dtype=object)[df["robot"].to_numpy(dtype=np.int64)]
    df["order"] = order
    return df.reindex(columns=list(LINE_EVENT_COLUMNS)).reset_index(drop=True)
