"""A batch-vectorized NumPy implementation of continuous mode (Table 4's setting) for
fs, greedy_nc and greedy: the baseline of ``deltasort bench --mode continuous``.

R independent streams of K beats each run at once: the beats of a stream follow one
another on one clock (a beat starts when the previous one ends, from where the robot
stopped), the only Python loops run over the beats and their slots, and every (N, R)
operation keeps the dtype it is given (float32 in the benchmark). It follows the
engine's step (:func:`deltasort_jax.engine.simulate.beat_step` with waiting): at each
slot, pending items that can no longer be met are lost; if a stream has no candidate but
items of the beat still have to enter, the robot waits until the first of them crosses
``x_max`` and the test is repeated then; the policy's least cost among the entered,
reachable items is picked (eq. 9, dwell, bow to the slot, dwell). A slot left empty
leaves the clock where it was.

The techniques are :mod:`.numpy_batch`'s (item-major live rows compacted as items are
placed, the exact reachability test only near ``x_min``, constants dropped from the
costs, eq. 9 on the picked items only, in-place updates), except that the robot's
position is per stream here (a beat may end on an empty slot).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from .numpy_batch import certainly_reachable_x, check_inputs, first_min_lane, intercept_from
from .physics import FOUR_MINUS_PI, MoveLaw, move_duration, reachable


def simulate_continuous_runs_numpy(layouts: np.ndarray, params: Any, policy: str) -> dict[str, np.ndarray]:
    """Simulate R continuous runs of K beats at once.

    Args:
        layouts: (R, K, N, 2) item positions at t = 0 of each run's clock, mm (beat k's
            items in row k, x > x_min).
        params: unbatched :class:`deltasort_jax.model.scene.Params` with NumPy fields;
            ``slots_mm`` is (N, 2). Their dtype should match ``layouts``'.
        policy: ``fs``, ``greedy_nc`` or ``greedy``.
    Returns:
        dict with ``beat_time_s`` (R, K), ``t_end_s`` (R, K), ``misses`` (R, K) int and
        ``items`` (R, K, N) int (the item placed in each slot, -1 if it stayed empty).
    """
    layouts, slots, c = check_inputs(layouts, params, policy, "(R, K, N, 2)")
    dtype = layouts.dtype
    nr, nk, n, _ = layouts.shape
    v, h, r = c["belt_speed_mm_s"], c["h_mm"], c["corner_radius_mm"]
    x_min, x_max = c["x_min_mm"], c["x_max_mm"]
    if nr and layouts[..., 0].min() <= x_min:
        raise ValueError(f"layouts x must be > x_min_mm = {x_min}")
    law = MoveLaw(np.asarray(h, dtype), np.asarray(r, dtype), np.asarray(c["v_max_mm_s"], dtype),
                  np.asarray(c["a_max_mm_s2"], dtype))
    start = np.asarray(params.start_xy_mm, dtype)
    slots_f = slots.tolist()
    sources = [start.tolist()] + slots_f  # every place the robot leaves from
    near_x = certainly_reachable_x(c, sources, float(layouts[..., 1].min()),
                                   float(layouts[..., 1].max())) if nr else x_min
    g_short, g_off = 1.0 - 0.5 * FOUR_MINUS_PI, FOUR_MINUS_PI * min(r, h)
    f_scale, f_shift, f_off = 1.0 / c["f_unit_mm"], c["f_offset"] - x_min / c["f_unit_mm"], c["f_offset"]
    lam = c["lam"]
    lane_t = np.int8 if n < 128 else np.int32
    lanes_down = np.arange(n, 0, -1, dtype=lane_t)[:, None]
    cols = np.arange(nr)

    t = np.zeros(nr, dtype)
    px, py = np.full(nr, start[0], dtype), np.full(nr, start[1], dtype)
    out_bt = np.zeros((nr, nk), dtype)
    out_end = np.zeros((nr, nk), dtype)
    out_miss = np.zeros((nr, nk), np.int64)
    out_items = np.full((nr, nk, n), -1, np.int64)
    buf = [np.empty((n, nr), dtype) for _ in range(4)]
    is_min, score = np.empty((n, nr), bool), np.empty((n, nr), lane_t)

    def mark_lost(tt, xa, ya, da):
        """Pending live items that cannot be met at tt (from the robot's place) -> +inf."""
        near = (xa < near_x + v * tt) & (da == 0)
        if near.any():
            ri, ci = np.nonzero(near)
            ok = reachable(px[ci], py[ci], xa[ri, ci] - v * tt[ci], ya[ri, ci], v, x_min, law)
            da[ri[~ok], ci[~ok]] = np.inf

    def cost_of(tt, xa, ya, da, ea, sx, sy, cost, x, d, e):
        """The policy's cost at tt (constants dropped); +inf for lost or not yet entered items."""
        np.subtract(xa, v * tt, out=x)
        if policy == "fs":
            np.add(xa, da, out=cost)
        else:
            for qx, qy, first in ((px, py, True), (sx, sy, False)):
                np.subtract(x, qx, out=d)
                np.multiply(d, d, out=d)
                np.subtract(ya, qy, out=e)
                np.multiply(e, e, out=e)
                np.add(d, e, out=d)
                np.sqrt(d, out=d)
                np.multiply(d, g_short, out=e)
                np.subtract(d, g_off, out=d)
                np.maximum(d, e, out=cost if first else d)
                if not first:
                    np.add(cost, d, out=cost)
            if policy == "greedy":
                np.multiply(x, f_scale, out=d)
                np.add(d, f_shift, out=d)
                np.maximum(d, f_off, out=d)
                np.divide(lam, d, out=d)
                d[x >= 0] = 0.0
                np.subtract(cost, d, out=cost)
            np.add(cost, da, out=cost)
        cost[ea > tt] = np.inf  # not entered yet (t < entry time)

    for kb in range(nk):
        x0 = np.ascontiguousarray(layouts[:, kb, :, 0].T)  # (N, R) item-major, live rows first
        y0 = np.ascontiguousarray(layouts[:, kb, :, 1].T)
        gap = np.maximum(x0 - x_max, 0.0)
        if v > 0:
            entry = np.where(gap > 0, gap / v, 0.0).astype(dtype)
        else:
            entry = np.where(gap > 0, np.inf, 0.0).astype(dtype)
        idx = np.broadcast_to(np.arange(n, dtype=np.int32)[:, None], (n, nr)).copy()
        dead = np.zeros((n, nr), dtype)
        t_begin = t.copy()
        filled = np.zeros(nr, np.int64)
        for i in range(n):
            # live rows: a stream's unplaced items are its first n - filled rows (placed ones
            # are moved behind them, +inf); the block is as wide as the stream with most left
            kl = n - int(filled.min())
            sx, sy = slots_f[i]
            xa, ya, da, ea = x0[:kl], y0[:kl], dead[:kl], entry[:kl]
            x, cost, d, e = (a[:kl] for a in buf)
            mark_lost(t, xa, ya, da)
            cost_of(t, xa, ya, da, ea, sx, sy, cost, x, d, e)
            cmin = cost.min(axis=0)
            # 2. no candidate but items still to enter: wait for the first, test again
            pending = da == 0
            first_entry = np.where(pending, ea, np.inf).min(axis=0)
            must_wait = (cmin == np.inf) & pending.any(axis=0) & np.isfinite(first_entry)
            tt = t
            if must_wait.any():
                tt = np.where(must_wait, np.maximum(t, first_entry), t).astype(dtype)
                w = np.nonzero(must_wait)[0]
                sub = np.ix_(np.arange(kl), w)
                xs, ys, ds, es = xa[sub], ya[sub], da[sub], ea[sub]
                px_all, py_all = px, py
                px, py = px_all[w], py_all[w]
                near = (xs < near_x + v * tt[w]) & (ds == 0)
                if near.any():
                    ri, ci = np.nonzero(near)
                    ok = reachable(px[ci], py[ci], xs[ri, ci] - v * tt[w][ci], ys[ri, ci], v, x_min, law)
                    ds[ri[~ok], ci[~ok]] = np.inf
                da[sub] = ds
                cw, xw, dw, ew = (np.empty_like(xs) for _ in range(4))
                cost_of(tt[w], xs, ys, ds, es, sx, sy, cw, xw, dw, ew)
                px, py = px_all, py_all
                cost[sub], x[sub] = cw, xw
                cmin = cost.min(axis=0)
            jc = first_min_lane(cost, cmin, is_min[:kl], lanes_down[:kl], score[:kl], n)
            has = cmin < np.inf

            # 3. eq. 9 from each stream's robot position, the dwells and the carry
            ax, ay = x[jc, cols], ya[jc, cols]
            tau = intercept_from(px, py, ax, ay, c, dtype)
            dx, dy = sx - (ax - v * tau), sy - ay
            t_free = tt + tau + c["pick_dwell_s"] + move_duration(np.sqrt(dx * dx + dy * dy), law) \
                + c["place_dwell_s"]
            np.copyto(t, t_free, where=has, casting="same_kind")
            px[has], py[has] = sx, sy
            out_items[:, kb, i] = np.where(has, idx[jc, cols], -1)
            # the placed item changes place with the stream's last unplaced one
            hr = np.nonzero(has)[0]
            jh, last = jc[hr], n - 1 - filled[hr]
            for arr in (x0, y0, idx, dead, entry):
                picked = arr[jh, hr]
                arr[jh, hr] = arr[last, hr]
                arr[last, hr] = picked
            dead[last, hr] = np.inf
            filled += has
        out_bt[:, kb] = t - t_begin
        out_end[:, kb] = t
        out_miss[:, kb] = n - filled
    return {"beat_time_s": out_bt, "t_end_s": out_end, "misses": out_miss, "items": out_items}
