"""A batch-vectorized NumPy implementation of single-beat mode (fs, greedy_nc, greedy).

This is the baseline that ``deltasort bench`` measures the JAX engine against, and a
second cross-check of it: the B beats of a batch are (B, N) arrays, the only Python
loop runs over the N slots, and every operation keeps the dtype it is given (float32
in the benchmark). It follows the engine's semantics for single beats (every beat
from t = 0 at ``start_xy_mm``, all items inside the workspace at the start, so the
robot never waits for an arrival): at each slot, pending items that can no longer be
met before ``x_min`` are lost, the policy's cost is taken over the remaining entered
items at the decision time, the robot meets the chosen item (eq. 9, as many Newton
steps as the engine takes), dwells, carries it along a bow to the slot and dwells
again. The physics is the baselines' own (:mod:`.physics`).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from .physics import MoveLaw, bow_length, intercept_time, move_duration, reachable, risk_f

NUMPY_POLICIES = ("fs", "greedy_nc", "greedy")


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
    if policy not in NUMPY_POLICIES:
        raise ValueError(f"policy must be one of {NUMPY_POLICIES}, got {policy!r}")
    layouts = np.asarray(layouts)
    if layouts.ndim != 3 or layouts.shape[2] != 2:
        raise ValueError(f"layouts must have shape (B, N, 2), got {layouts.shape}")
    dtype = layouts.dtype
    b, n, _ = layouts.shape
    slots = np.asarray(params.slots_mm, dtype=dtype)
    if slots.shape != (n, 2):
        raise ValueError(f"params.slots_mm must be ({n}, 2) for {n} items per beat, got {slots.shape}")
    c = {name: np.asarray(getattr(params, name), dtype=dtype) for name in (
        "belt_speed_mm_s", "lam", "a_max_mm_s2", "v_max_mm_s", "h_mm", "corner_radius_mm",
        "pick_dwell_s", "place_dwell_s", "x_min_mm", "x_max_mm", "f_unit_mm", "f_offset")}
    v, h, r = c["belt_speed_mm_s"], c["h_mm"], c["corner_radius_mm"]
    law = MoveLaw(h, r, c["v_max_mm_s"], c["a_max_mm_s2"])
    x_min, x_max = c["x_min_mm"], c["x_max_mm"]

    x0 = layouts[..., 0]
    y0 = layouts[..., 1]
    rows = np.arange(b)
    t = np.zeros(b, dtype)
    px = np.full(b, np.asarray(params.start_xy_mm, dtype)[0], dtype)
    py = np.full(b, np.asarray(params.start_xy_mm, dtype)[1], dtype)
    pending = np.ones((b, n), bool)  # neither taken nor lost
    lost = np.zeros((b, n), bool)
    items = np.full((b, n), -1, dtype=np.int64)
    inf = np.array(np.inf, dtype)

    for i in range(n):
        x = x0 - v * t[:, None]
        ok = reachable(px[:, None], py[:, None], x, y0, v, x_min, law)
        lost |= pending & ~ok
        pending &= ok
        cand = pending & (x <= x_max)

        if policy == "fs":
            cost = x
        else:  # eqs. 7-8, positions at the decision time
            d1 = np.hypot(x - px[:, None], y0 - py[:, None])
            d2 = np.hypot(x - slots[i, 0], y0 - slots[i, 1])
            cost = bow_length(d1, h, r) + bow_length(d2, h, r)
            if policy == "greedy":  # eqs. 11-12
                cost = cost - c["lam"] * risk_f(x, x_min, c["f_unit_mm"], c["f_offset"])
        j = np.argmin(np.where(cand, cost, inf), axis=1)
        has = cand[rows, j]

        # eq. 9 by Newton's method from tau_0 = T(S(|A - P|))
        ax, ay = x[rows, j], y0[rows, j]
        tau = intercept_time(px, py, ax, ay, v, law)
        pick_x = ax - v * tau
        d2 = np.hypot(slots[i, 0] - pick_x, slots[i, 1] - ay)
        t_free = t + tau + c["pick_dwell_s"] + move_duration(d2, law) + c["place_dwell_s"]

        t = np.where(has, t_free, t).astype(dtype)
        px = np.where(has, slots[i, 0], px).astype(dtype)
        py = np.where(has, slots[i, 1], py).astype(dtype)
        items[:, i] = np.where(has, j, -1)
        pending[rows[has], j[has]] = False

    misses = lost.sum(axis=1) + pending.sum(axis=1)  # pending at the end count as lost
    return {"beat_time_s": t, "items": items, "misses": misses.astype(np.int64)}
