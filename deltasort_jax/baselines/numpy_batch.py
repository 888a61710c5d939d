"""A batch-vectorized NumPy implementation of single-beat mode (fs, greedy_nc, greedy).

This is the baseline that ``deltasort bench`` measures the JAX engine against, and a
second cross-check of it, written as a careful NumPy programmer would write it: the B
beats of a batch are (B, N) arrays, the only Python loop runs over the N slots, and
every operation keeps the dtype it is given (float32 in the benchmark). It follows the
engine's semantics for single beats (every beat from t = 0 at ``start_xy_mm``, all
items inside the workspace at the start, so the robot never waits for an arrival): at
each slot, pending items that can no longer be met before ``x_min`` are lost, the
policy's cost is taken over the remaining items at the decision time, the robot meets
the chosen item (eq. 9, as many Newton steps as the engine takes), dwells, carries it
along a bow to the slot and dwells again. The physics is the baselines' own
(:mod:`.physics`).

What makes it fast (each exact, measured on the benchmark's batch of 4096 beats):

* **The robot is at the same place in every beat.** At slot ``i`` it stands at slot
  ``i - 1`` (at the start for ``i = 0``) in every beat that filled slot ``i - 1``; a
  single beat leaves a slot empty only when every pending item has just been lost, so
  the beats that did not have nothing left to pick. ``P`` is then two Python floats
  per step, not (B,) arrays.
* **Live items only.** The item axis is compacted as items are placed: the picked
  item's column is swapped with the last live one and the live width shrinks by one
  per slot, so step ``i`` works on ``N - i`` columns (half the work over a beat).
  Lost items keep their column with an infinite cost.
* **The cheapest exact reachability test.** An item further than ``v T_max`` from
  ``x_min`` (``T_max``: the longest move from any place the robot leaves from to any
  point of ``x = x_min`` at the items' y, with a margin far above rounding) is
  reachable; only the few nearer items get the exact test of
  :func:`.physics.reachable`.
* **Constants dropped from the costs.** Both bows climb and descend ``h``, so the
  greedy cost is ``g(d1) + g(d2) - lambda f(x)`` with ``g(d) = d - (4 - pi)
  min(R, d/2)`` (``S(d) = g(d) + 2h``; ``R <= h``); FS's cost ``x0 - v t`` orders
  like ``x0`` in every beat (one ``t`` per beat).
* **In-place updates** into preallocated buffers (``out=``), so a step allocates
  almost nothing; eq. 9's Newton steps run on the (B,) picked items only.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from .physics import FOUR_MINUS_PI, K_MT, NEWTON_STEPS, SHORT_BOW_SLOPE, MoveLaw, move_duration, reachable

NUMPY_POLICIES = ("fs", "greedy_nc", "greedy")
# relative and absolute margin (mm) of the "certainly reachable" shortcut: far above the
# rounding of x = x0 - v t and of T(S(d)) in float32, far below the width of the band
# that needs the exact test
_NEAR_REL, _NEAR_ABS_MM = 1e-3, 1e-2


def scalars_of(params, dtype) -> dict[str, float]:
    """The parameters as Python floats, rounded to ``dtype`` (as the engine holds them)."""
    names = ("belt_speed_mm_s", "lam", "a_max_mm_s2", "v_max_mm_s", "h_mm", "corner_radius_mm",
             "pick_dwell_s", "place_dwell_s", "x_min_mm", "x_max_mm", "f_unit_mm", "f_offset")
    return {name: float(np.asarray(getattr(params, name), dtype=dtype)) for name in names}


def intercept_from(px: float, py: float, ax, ay, c: dict, dtype):
    """eq. 9 for the (B,) picked items from the common robot position ``(px, py)``.

    The Newton steps of :func:`.physics.intercept_time` (same start, count and update,
    same rounding), with the robot's coordinates as Python floats; a branch of the
    motion law or of the bow that no item takes is not evaluated, and the steps stop
    early once one changes nothing (a fixed point: the rest would not either).

    Args:
        px, py: where the robot leaves from, mm.
        ax, ay: (B,) the items at the decision time, mm.
        c: :func:`scalars_of` of the parameters.
        dtype: the float type.
    Returns:
        tau (B,), s.
    """
    v, h, r, v_max, a_max = (c[k] for k in ("belt_speed_mm_s", "h_mm", "corner_radius_mm",
                                            "v_max_mm_s", "a_max_mm_s2"))
    t_a = v_max / (K_MT * a_max)
    s_switch = v_max * t_a
    r_eff_max = min(r, h)
    ka = K_MT * a_max
    dy2 = ay - py
    dy2 *= dy2

    def g_and_slope(d, slope: bool):
        """T(S(d)) and, with ``slope``, d T(S(d)) / dd."""
        s = d + 2.0 * h - FOUR_MINUS_PI * np.minimum(np.minimum(r, 0.5 * d), h)
        long_move = s >= s_switch
        n_long = np.count_nonzero(long_move)
        if n_long == long_move.size:
            g, dt_ds = s / v_max + t_a, 1.0 / v_max
        elif n_long == 0:
            g = 2.0 * np.sqrt(np.maximum(s, 0.0) / ka)
            dt_ds = 1.0 / np.sqrt(ka * np.maximum(s, 1e-12)) if slope else None
        else:
            g = np.where(long_move, s / v_max + t_a, 2.0 * np.sqrt(np.maximum(s, 0.0) / ka))
            dt_ds = np.where(long_move, 1.0 / v_max, 1.0 / np.sqrt(ka * np.maximum(s, 1e-12))) if slope else None
        if not slope:
            return g, None
        short_bow = 0.5 * d < r_eff_max
        ds_dd = np.where(short_bow, SHORT_BOW_SLOPE, 1.0) if short_bow.any() else 1.0
        return g, dt_ds * ds_dd

    dx = ax - px
    tau, _ = g_and_slope(np.sqrt(dx * dx + dy2), False)
    tau = tau.astype(dtype, copy=False)
    for _ in range(NEWTON_STEPS):
        x = ax - v * tau
        dx = x - px
        d = np.sqrt(dx * dx + dy2)
        g, dg_dd = g_and_slope(d, True)
        positive = d > 0
        dd_dtau = -v * dx / d if positive.all() else np.where(positive, -v * dx / np.where(positive, d, 1.0), 0.0)
        new = (tau - (g - tau) / (dg_dd * dd_dtau - 1.0)).astype(dtype, copy=False)
        if np.array_equal(new, tau):  # a fixed point: the remaining steps would change nothing
            break
        tau = new
    return tau


def certainly_reachable_x(c: dict, sources, y_lo: float, y_hi: float) -> float:
    """An x above which every item with y in [y_lo, y_hi] is reachable from every source.

    The longest move from any of ``sources`` ((px, py) pairs, mm) to the line
    ``x = x_min`` at those y takes ``T_max``; an item further than ``v T_max`` from
    ``x_min`` passes :func:`.physics.reachable` from any of them. A relative and an
    absolute margin far above rounding are added: only items below the returned x need
    the exact test.

    Args:
        c: :func:`scalars_of` of the parameters.
        sources: iterable of (px, py), mm.
        y_lo, y_hi: the items' y range, mm.
    Returns:
        x, mm.
    """
    x_min = c["x_min_mm"]
    d_far = max(float(np.hypot(x_min - px, max(abs(y_lo - py), abs(y_hi - py)))) for px, py in sources)
    law = MoveLaw(c["h_mm"], c["corner_radius_mm"], c["v_max_mm_s"], c["a_max_mm_s2"])
    band = c["belt_speed_mm_s"] * float(move_duration(np.float64(d_far), law))
    return x_min + band * (1.0 + _NEAR_REL) + _NEAR_ABS_MM


def check_inputs(layouts, params: Any, policy: str, shape: str):
    """The baselines' input checks: the policy, the layouts' shape (``(B, N, 2)`` or
    ``(R, K, N, 2)``: the last axis 2), the slots (N, 2). Returns ``(layouts, slots,
    scalars_of(params))`` in the layouts' dtype."""
    if policy not in NUMPY_POLICIES:
        raise ValueError(f"policy must be one of {NUMPY_POLICIES}, got {policy!r}")
    layouts = np.asarray(layouts)
    if layouts.ndim != shape.count(",") + 1 or layouts.shape[-1] != 2:
        raise ValueError(f"layouts must have shape {shape}, got {layouts.shape}")
    n = layouts.shape[-2]
    slots = np.asarray(params.slots_mm, dtype=layouts.dtype)
    if slots.shape != (n, 2):
        raise ValueError(f"params.slots_mm must be ({n}, 2) for {n} items per beat, got {slots.shape}")
    return layouts, slots, scalars_of(params, layouts.dtype)


def first_min_lane(cost, cmin, is_min, lanes_down, score, n: int):
    """Lane of the first least cost of each column (the engine's tie rule): the
    highest ``n - lane`` among the minima, via in-place buffers (4x cheaper than
    ``argmin`` along either axis)."""
    np.equal(cost, cmin, out=is_min)
    np.multiply(is_min, lanes_down, out=score)
    return (n - score.max(axis=0)).astype(np.intp)


def simulate_single_beats_numpy(layouts: np.ndarray, params: Any, policy: str) -> dict[str, np.ndarray]:
    """Simulate B independent single beats at once.

    Args:
        layouts: (B, N, 2) item positions at t = 0, mm (x in (x_min, x_max]).
        params: unbatched :class:`deltasort_jax.model.scene.Params` with NumPy fields;
            ``slots_mm`` is (N, 2). Their dtype should match ``layouts``'.
        policy: ``fs``, ``greedy_nc`` or ``greedy``.
    Returns:
        dict with ``beat_time_s`` (B,), ``items`` (B, N) int (the item placed in each
        slot, -1 if it stayed empty) and ``misses`` (B,) int.
    """
    layouts, slots, c = check_inputs(layouts, params, policy, "(B, N, 2)")
    dtype = layouts.dtype
    b, n, _ = layouts.shape
    v, h, r = c["belt_speed_mm_s"], c["h_mm"], c["corner_radius_mm"]
    x_min, x_max = c["x_min_mm"], c["x_max_mm"]
    if b and (layouts[..., 0].max() > x_max or layouts[..., 0].min() <= x_min):
        raise ValueError(f"layouts x must lie in (x_min_mm, x_max_mm] = ({x_min}, {x_max}] (single beats "
                         f"start with every item inside the workspace)")
    law = MoveLaw(np.asarray(h, dtype), np.asarray(r, dtype), np.asarray(c["v_max_mm_s"], dtype),
                  np.asarray(c["a_max_mm_s2"], dtype))
    start = [float(a) for a in np.asarray(params.start_xy_mm, dtype)]
    sources = np.concatenate([np.asarray([start], dtype), slots[:-1]])  # where the robot leaves slot i from
    slots_f = slots.tolist()
    sources_f = sources.tolist()

    # live-item arrays, item-major (N, B) so that the live rows [:k] are one contiguous
    # block, compacted as items are placed
    x0 = np.ascontiguousarray(layouts[..., 0].T)
    y0 = np.ascontiguousarray(layouts[..., 1].T)
    idx = np.broadcast_to(np.arange(n, dtype=np.int32)[:, None], (n, b)).copy()
    dead = np.zeros((n, b), dtype)  # 0 for pending items, +inf once lost
    near_x = certainly_reachable_x(c, sources_f, float(y0.min()), float(y0.max())) if b else x_min

    cols = np.arange(b)
    t = np.zeros(b, dtype)
    filled = np.zeros(b, np.int64)
    items = np.full((n, b), -1, dtype=np.int64)
    buf = [np.empty((n, b), dtype) for _ in range(4)]
    lane_t = np.int8 if n < 128 else np.int32
    lanes_down = np.arange(n, 0, -1, dtype=lane_t)[:, None]  # n - lane: the first minimum scores highest
    is_min, score = np.empty((n, b), bool), np.empty((n, b), lane_t)
    g_short = 1.0 - 0.5 * FOUR_MINUS_PI  # g(d) = max(g_short d, d - (4 - pi) R) = d - (4 - pi) min(R, d/2)
    g_off = FOUR_MINUS_PI * min(r, h)
    f_scale, f_shift, f_off = 1.0 / c["f_unit_mm"], c["f_offset"] - x_min / c["f_unit_mm"], c["f_offset"]
    lam = c["lam"]

    def add_g(d, out, tmp):
        """out += g(d); d is overwritten."""
        np.multiply(d, g_short, out=tmp)
        np.subtract(d, g_off, out=d)
        np.maximum(d, tmp, out=d)
        np.add(out, d, out=out)

    def dist(x, y, px, py, out, tmp):
        """out = |(x, y) - (px, py)| for the live items."""
        np.subtract(x, px, out=out)
        np.multiply(out, out, out=out)
        np.subtract(y, py, out=tmp)
        np.multiply(tmp, tmp, out=tmp)
        np.add(out, tmp, out=out)
        np.sqrt(out, out=out)

    for i in range(n):
        k = n - i  # live rows
        px, py = sources_f[i]
        sx, sy = slots_f[i]
        xa, ya, da = x0[:k], y0[:k], dead[:k]
        x, cost, d, e = (a[:k] for a in buf)
        np.subtract(xa, v * t, out=x)  # x at the decision time

        # 1. reachability: only items near x_min need the exact test
        near = x < near_x
        if near.any():
            ri, ci = np.nonzero(near)
            ok = reachable(px, py, x[ri, ci], ya[ri, ci], v, x_min, law)
            da[ri[~ok], ci[~ok]] = np.inf

        # 2. the policy's cost (constants dropped), +inf for lost items
        if policy == "fs":
            np.add(xa, da, out=cost)  # x0 - v t orders like x0 within a beat
        else:
            cost.fill(0.0)
            dist(x, ya, px, py, d, e)
            add_g(d, cost, e)
            dist(x, ya, sx, sy, d, e)
            add_g(d, cost, e)
            if policy == "greedy":  # eqs. 11-12: - lambda / max((x - x_min) / unit + offset, offset) where x < 0
                np.multiply(x, f_scale, out=d)
                np.add(d, f_shift, out=d)
                np.maximum(d, f_off, out=d)
                np.divide(lam, d, out=d)
                np.less(x, 0.0, out=is_min[:k])
                np.multiply(d, is_min[:k], out=d)
                np.subtract(cost, d, out=cost)
            np.add(cost, da, out=cost)
        # the first least cost of each beat: min, then the highest (n - lane) among the minima
        cmin = cost.min(axis=0)
        jc = first_min_lane(cost, cmin, is_min[:k], lanes_down[:k], score[:k], n)
        has = cmin < np.inf

        # 3. eq. 9, the two dwells and the carry to the slot
        ax, ay = x[jc, cols], ya[jc, cols]
        tau = intercept_from(px, py, ax, ay, c, dtype)
        dx, dy = sx - (ax - v * tau), sy - ay
        d2 = np.sqrt(dx * dx + dy * dy)
        t_free = t + tau + c["pick_dwell_s"] + move_duration(d2, law) + c["place_dwell_s"]
        np.copyto(t, t_free, where=has, casting="same_kind")
        items[i] = np.where(has, idx[jc, cols], -1)
        filled += has

        # 4. compact: the picked item changes place with the last live one
        last = k - 1
        for arr in (x0, y0, idx, dead):
            picked = arr[jc, cols]
            arr[jc, cols] = arr[last]
            arr[last] = picked
    return {"beat_time_s": t, "items": np.ascontiguousarray(items.T), "misses": (n - filled).astype(np.int64)}
