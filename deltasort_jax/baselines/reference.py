"""A plain NumPy/Python float64 reference simulator: event by event, slow, obvious.

It is written independently of :mod:`deltasort_jax.engine` and :mod:`deltasort_jax.model`:
the closed forms of the model come from the baselines' own :mod:`.physics`, in plain
Python floats. Where the engine takes shortcuts, this module does the obvious thing
instead:

* eq. 9 (interception) is solved by bracketing
  (:func:`deltasort_jax.baselines.physics.intercept_time_exact`, brentq on
  ``F(tau) = tau - T(S(|A(t + tau) - P|))`` to 1e-12 s), not by Newton steps;
* an item is reachable iff the solved pick point has ``x > x_min`` (the engine
  uses an equivalent closed-form test);
* policies are loops over the items with a strict ``<`` (ties -> lowest index).

Semantics (``docs/model.md#reachability-and-misses`` and ``#waiting``; the engine's
docstring): at each slot, with the robot free at time ``t`` at ``P``: (1) pending
items (neither taken nor lost) that cannot be met before ``x_min`` are lost at
``min(t_cross, t)``; candidates are the reachable pending items already inside
(``x <= x_max``); (2) without a candidate but with pending items, wait for the first
pending item to enter and redo (1); (3) pick the candidate of least cost (positions
at the decision time), meet it (eq. 9), dwell, carry it to the slot, dwell. A slot
without candidate stays empty and the clock is unchanged. Pending items left at the
end of a beat are lost at the beat's end.

An item counts as entered when ``x0 - v t <= x_max`` *or* ``t`` has reached its entry
time ``(x0 - x_max) / v``, so an item the robot waited for is inside at that instant
whatever the rounding. Single beats wait too if an item starts beyond ``x_max``; the
engine's single mode skips the waiting pass and ``check_layout`` forbids such
layouts, so on valid single-beat layouts both agree.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import numpy as np

from .physics import (
    MoveLaw,
    bow_length_scalar,
    cross_time,
    entry_time,
    intercept_time_exact,
    move_time_scalar,
    risk_f_scalar,
)

MODES = ("single", "continuous")
POLICIES = ("fs", "greedy_nc", "greedy", "order")


@dataclasses.dataclass(frozen=True)
class RefParams:
    """The numbers the reference needs, as Python floats (mm, s)."""

    belt_speed_mm_s: float
    lam: float
    a_max_mm_s2: float
    v_max_mm_s: float
    h_mm: float
    corner_radius_mm: float
    pick_dwell_s: float
    place_dwell_s: float
    x_min_mm: float
    x_max_mm: float
    f_unit_mm: float
    f_offset: float
    start_xy_mm: tuple[float, float]
    slots_mm: tuple[tuple[float, float], ...]

    @classmethod
    def from_params(cls, params: Any) -> RefParams:
        """From a :class:`deltasort_jax.model.scene.Params` (unbatched; any float dtype)."""
        if isinstance(params, RefParams):
            return params
        kw = {}
        for f in dataclasses.fields(cls):
            arr = np.asarray(getattr(params, f.name), dtype=np.float64)
            if f.name == "start_xy_mm":
                kw[f.name] = (float(arr[0]), float(arr[1]))
            elif f.name == "slots_mm":
                kw[f.name] = tuple((float(a), float(b)) for a, b in arr.reshape(-1, 2))
            else:
                if arr.shape != ():
                    raise ValueError(f"params.{f.name} must be a scalar (unbatched), got shape {arr.shape}")
                kw[f.name] = float(arr)
        return cls(**kw)

    @property
    def law(self) -> MoveLaw:
        """h, R, v_max, a_max of every move."""
        return MoveLaw(self.h_mm, self.corner_radius_mm, self.v_max_mm_s, self.a_max_mm_s2)


def solve_intercept(robot_xy, item_xy, p: RefParams) -> float:
    """eq. 9 to 1e-12 s for a robot at ``robot_xy`` and an item at ``item_xy`` (at the
    decision time), on an unbounded belt
    (:func:`deltasort_jax.baselines.physics.intercept_time_exact`)."""
    return intercept_time_exact(float(robot_xy[0]), float(robot_xy[1]), float(item_xy[0]), float(item_xy[1]),
                                p.belt_speed_mm_s, p.law)


# ---------------------------------------------------------------------------------
# results
# ---------------------------------------------------------------------------------
@dataclasses.dataclass
class ReferenceBeat:
    """One beat, per slot (N,) arrays in fill order; ``item`` is -1 (and the rest NaN)
    where a slot stayed empty; ``lost_t`` (N,) per item (inf if placed)."""

    t_begin_s: float
    t_end_s: float
    item: np.ndarray
    t_start: np.ndarray
    t_pick: np.ndarray
    pick_xy: np.ndarray
    t_place: np.ndarray
    place_xy: np.ndarray
    pick_path: np.ndarray
    place_path: np.ndarray
    lost_t: np.ndarray
    robot_xy: np.ndarray

    @property
    def beat_time_s(self) -> float:
        return self.t_end_s - self.t_begin_s

    @property
    def misses(self) -> int:
        return int(np.isfinite(self.lost_t).sum())

    @property
    def lost_items(self) -> list[tuple[int, float]]:
        """(item, lost time) for each lost item, in time order."""
        idx = np.flatnonzero(np.isfinite(self.lost_t))
        return sorted(((int(j), float(self.lost_t[j])) for j in idx), key=lambda e: (e[1], e[0]))

    @property
    def strokes_mm(self) -> float:
        return float(np.nansum(self.pick_path) + np.nansum(self.place_path))


@dataclasses.dataclass
class ReferenceRun:
    """All beats of a run; the array properties stack them along a leading K axis."""

    beats: list[ReferenceBeat]

    def _stack(self, name: str) -> np.ndarray:
        return np.stack([np.asarray(getattr(b, name)) for b in self.beats])

    def __getattr__(self, name: str) -> np.ndarray:
        if name.startswith("_") or name == "beats":
            raise AttributeError(name)
        if name in {f.name for f in dataclasses.fields(ReferenceBeat)} | {
            "beat_time_s", "misses", "strokes_mm"
        }:
            return self._stack(name)
        raise AttributeError(name)


# ---------------------------------------------------------------------------------
# the simulator
# ---------------------------------------------------------------------------------
def simulate_beat_reference(
    items_xy, params: Any, policy: str, t0: float = 0.0, robot_xy=None, priority=None
) -> ReferenceBeat:
    """Simulate one beat event by event.

    Args:
        items_xy: (N, 2) item positions at t = 0 of the run's clock, mm.
        params: :class:`deltasort_jax.model.scene.Params` (unbatched) or :class:`RefParams`.
        policy: ``fs``, ``greedy_nc``, ``greedy`` or ``order``.
        t0: when the beat starts (robot free), s.
        robot_xy: (2,) robot position at t0 (default ``start_xy_mm``).
        priority: (N,) rank of each item in the plan (``order`` policy).
    Returns:
        :class:`ReferenceBeat`.
    """
    if policy not in POLICIES:
        raise ValueError(f"policy must be one of {POLICIES}, got {policy!r}")
    p = RefParams.from_params(params)
    items = np.asarray(items_xy, dtype=np.float64)
    n = items.shape[0]
    if len(p.slots_mm) != n:
        raise ValueError(f"items per beat ({n}) must equal the number of slots ({len(p.slots_mm)})")
    x0 = [float(a) for a in items[:, 0]]
    y0 = [float(a) for a in items[:, 1]]
    prio = list(range(n)) if priority is None else [float(a) for a in np.asarray(priority)]
    v = p.belt_speed_mm_s

    def x_at(j: int, t: float) -> float:
        return x0[j] - v * t

    t_cross = cross_time(items[:, 0], v, p.x_min_mm).tolist()
    t_entry = entry_time(items[:, 0], v, p.x_max_mm).tolist()

    def entered(j: int, t: float) -> bool:
        # x(t) <= x_max; the second test keeps an item that we waited for "entered"
        # at its entry time whatever the rounding of x0 - v * t.
        return x_at(j, t) <= p.x_max_mm or t >= t_entry[j]

    taken = [False] * n
    lost = [False] * n
    lost_t = [math.inf] * n
    t = float(t0)
    robot = p.start_xy_mm if robot_xy is None else (float(robot_xy[0]), float(robot_xy[1]))

    out = dict(
        item=np.full(n, -1, dtype=np.int64),
        t_start=np.full(n, np.nan), t_pick=np.full(n, np.nan), pick_xy=np.full((n, 2), np.nan),
        t_place=np.full(n, np.nan), place_xy=np.full((n, 2), np.nan),
        pick_path=np.full(n, np.nan), place_path=np.full(n, np.nan),
    )

    def scan(t_dec: float) -> dict[int, float]:
        """Mark pending items that can no longer be met as lost; return the
        candidates as {item: tau}."""
        cands: dict[int, float] = {}
        for j in range(n):
            if taken[j] or lost[j]:
                continue
            tau = solve_intercept(robot, (x_at(j, t_dec), y0[j]), p)
            if x_at(j, t_dec) - v * tau > p.x_min_mm:
                if entered(j, t_dec):
                    cands[j] = tau
            else:
                lost[j] = True
                lost_t[j] = min(t_cross[j], t_dec)
        return cands

    for i, slot in enumerate(p.slots_mm):
        t_dec = t
        cands = scan(t_dec)
        pending = [j for j in range(n) if not (taken[j] or lost[j])]
        if not cands and pending:
            first = min(t_entry[j] for j in pending)
            if math.isfinite(first):
                t_dec = max(t, first)
                cands = scan(t_dec)
        if not cands:
            continue  # the slot stays empty, the clock does not move

        best, best_cost = -1, math.inf
        for j in sorted(cands):
            xj, yj = x_at(j, t_dec), y0[j]
            if policy == "fs":
                cost = xj
            elif policy == "order":
                cost = prio[j]
            else:
                d1 = math.hypot(xj - robot[0], yj - robot[1])
                d2 = math.hypot(xj - slot[0], yj - slot[1])
                cost = bow_length_scalar(d1, p.h_mm, p.corner_radius_mm) + bow_length_scalar(
                    d2, p.h_mm, p.corner_radius_mm
                )
                if policy == "greedy":
                    cost -= p.lam * risk_f_scalar(xj, p.x_min_mm, p.f_unit_mm, p.f_offset)  # eq. 11
            if cost < best_cost:
                best, best_cost = j, cost
        j = best
        tau = cands[j]
        t_pick = t_dec + tau
        pick = (x_at(j, t_pick), y0[j])
        d1 = math.hypot(pick[0] - robot[0], pick[1] - robot[1])
        d2 = math.hypot(slot[0] - pick[0], slot[1] - pick[1])
        s1 = bow_length_scalar(d1, p.h_mm, p.corner_radius_mm)
        s2 = bow_length_scalar(d2, p.h_mm, p.corner_radius_mm)
        t_place = t_pick + p.pick_dwell_s + move_time_scalar(s2, p.v_max_mm_s, p.a_max_mm_s2)
        out["item"][i] = j
        out["t_start"][i] = t_dec
        out["t_pick"][i] = t_pick
        out["pick_xy"][i] = pick
        out["t_place"][i] = t_place
        out["place_xy"][i] = slot
        out["pick_path"][i] = s1
        out["place_path"][i] = s2
        taken[j] = True
        t = t_place + p.place_dwell_s
        robot = slot

    for j in range(n):  # still pending at the end of the beat
        if not (taken[j] or lost[j]):
            lost[j] = True
            lost_t[j] = t
    return ReferenceBeat(
        t_begin_s=float(t0), t_end_s=t, lost_t=np.asarray(lost_t), robot_xy=np.asarray(robot), **out
    )


def simulate_reference(layout_xy, params: Any, policy: str, mode: str = "single", priority=None
                       ) -> ReferenceRun:
    """Simulate the K beats of a layout.

    Args:
        layout_xy: (K, N, 2) items of K beats at t = 0 (beat k owns row k), mm.
        params: unbatched :class:`deltasort_jax.model.scene.Params` or :class:`RefParams`.
        policy: ``fs``, ``greedy_nc``, ``greedy`` or ``order``.
        mode: ``single`` -- each beat from t = 0 at ``start_xy_mm``; ``continuous`` --
            beat k + 1 starts when beat k ends, where it ended.
        priority: (K, N) ranks for the ``order`` policy.
    Returns:
        :class:`ReferenceRun`.
    """
    if mode not in MODES:
        raise ValueError(f"mode must be one of {MODES}, got {mode!r}")
    p = RefParams.from_params(params)
    layout = np.asarray(layout_xy, dtype=np.float64)
    if layout.ndim != 3 or layout.shape[2] != 2:
        raise ValueError(f"layout must have shape (beats, items_per_beat, 2), got {layout.shape}")
    k, n, _ = layout.shape
    prio = np.broadcast_to(np.arange(n), (k, n)) if priority is None else np.asarray(priority)
    beats: list[ReferenceBeat] = []
    t, robot = 0.0, None
    for b in range(k):
        if mode == "single":
            beats.append(simulate_beat_reference(layout[b], p, policy, 0.0, None, prio[b]))
        else:
            res = simulate_beat_reference(layout[b], p, policy, t, robot, prio[b])
            beats.append(res)
            t, robot = res.t_end_s, res.robot_xy
    return ReferenceRun(beats)
