"""The static-belt optimum: a lower bound for every planner at belt speed 0."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from scipy.optimize import linear_sum_assignment

from ...model.motion import move_duration


def static_assignment_bound(layout_xy, params) -> np.ndarray:
    """Exact best beat time of each beat on a static belt (speed 0), by linear assignment.

    With the belt at rest the robot starts the pick for slot ``i`` at slot ``i - 1``
    (``start_xy`` for ``i = 0``) whichever item it takes, so a plan's beat time is the
    sum of ``C[i, j] = T(B_{i-1} -> A_j) + pick_dwell + T(A_j -> B_i) + place_dwell``
    over its (slot, item) pairs, and the optimum is a linear assignment problem
    (``scipy.optimize.linear_sum_assignment``). Move durations are the engine's
    (:func:`deltasort_jax.model.motion.move_duration`), in float64.

    Args:
        layout_xy: (K, N, 2) items, mm.
        params: :class:`deltasort_jax.model.scene.Params` (its belt speed is ignored).
    Returns:
        (K,) optimal beat times, s (float64).
    """
    p = jax.tree_util.tree_map(lambda a: np.asarray(a, np.float64), params)
    layout = np.asarray(layout_xy, dtype=np.float64)
    slots = p.slots_mm
    prev = np.concatenate([p.start_xy_mm[None, :], slots[:-1]], axis=0)  # B_{i-1}
    d_pick = np.linalg.norm(prev[None, :, None, :] - layout[:, None, :, :], axis=-1)  # (K, slot, item)
    d_place = np.linalg.norm(slots[None, :, None, :] - layout[:, None, :, :], axis=-1)
    with jax.enable_x64(True):
        cost = np.asarray(move_duration(jnp.asarray(d_pick, jnp.float64), p)
                          + move_duration(jnp.asarray(d_place, jnp.float64), p), dtype=np.float64)
    cost = cost + float(p.pick_dwell_s) + float(p.place_dwell_s)
    out = np.empty(layout.shape[0])
    for k in range(layout.shape[0]):
        rows, cols = linear_sum_assignment(cost[k])
        out[k] = cost[k][rows, cols].sum()
    return out
