"""Picking policies: each is a small cost function of the step state.

The simulator asks a policy for one cost per item and takes the masked argmin over
the candidates (items of the current beat that are not taken, not lost, inside the
workspace and still reachable). Ties go to the lowest item index, i.e. the most
downstream item at the beat's start.

* ``fs``        -- fixed sequence: the smallest current x first (the paper's FS).
* ``greedy_nc`` -- eqs. 7-8: ``S(B_{i-1} -> A_j) + S(A_j -> B_i)``, positions now.
* ``greedy``    -- eqs. 11-12: the same minus ``lambda * f(A_j.x)``.
* ``order``     -- a given pick order (``priority[j]`` = rank of item j), for the GA
  and for replaying a plan: the first item of the plan still available (ties in
  rank go to the lowest index).
"""

from __future__ import annotations

from typing import Any, NamedTuple

import jax.numpy as jnp

from ..model.motion import bow_path_length


class StepView(NamedTuple):
    """What a policy sees at a decision. Shapes for a beat of N items.

    Fields:
        x: (N,) item x at the decision time, mm.
        y: (N,) item y, mm.
        robot_xy: (2,) where the robot is (B_{i-1}, or O for the first slot).
        slot_xy: (2,) the slot to fill next (B_i).
        priority: (N,) rank of each item in a given order (``order`` policy):
            non-negative integers (the simulator compares ``rank * N + index`` as
            int32, so ranks must stay below 2**31 / N).
    """

    x: Any
    y: Any
    robot_xy: Any
    slot_xy: Any
    priority: Any


def risk_f(x_mm, params):
    """f of eq. 12, evaluated in ``f_unit`` (metres by default).

    0 for x >= 0; 1 / ((x - x_min) / unit + offset) for x_min < x < 0. Items past
    x_min are not candidates at all (the paper's "+infinity" branch would make a
    lost item the most attractive).
    """
    rel = (x_mm - params.x_min_mm) / params.f_unit_mm + params.f_offset
    return jnp.where(x_mm >= 0.0, 0.0, 1.0 / jnp.maximum(rel, params.f_offset))


def two_move_path(view: StepView, params):
    """S(B_{i-1} -> A_j) + S(A_j -> B_i) for every item (eq. 8 with eqs. 2-3's sign)."""
    d1 = jnp.sqrt((view.x - view.robot_xy[0]) ** 2 + (view.y - view.robot_xy[1]) ** 2)
    d2 = jnp.sqrt((view.x - view.slot_xy[0]) ** 2 + (view.y - view.slot_xy[1]) ** 2)
    return bow_path_length(d1, params.h_mm, params.corner_radius_mm) + bow_path_length(
        d2, params.h_mm, params.corner_radius_mm
    )


def fs_cost(view: StepView, params):
    return view.x


def greedy_nc_cost(view: StepView, params):
    return two_move_path(view, params)


def greedy_cost(view: StepView, params):  # eq. 11
    return two_move_path(view, params) - params.lam * risk_f(view.x, params)


def order_cost(view: StepView, params):
    """``rank * N + index`` as int32: distinct per item, least for the plan's first
    available item, and the item is the key mod N (an indexed cost, see
    :data:`INDEXED_COSTS`)."""
    n = view.priority.shape[0]
    lanes = jnp.arange(n, dtype=jnp.int32).reshape((n,) + (1,) * (view.priority.ndim - 1))
    return view.priority.astype(jnp.int32) * n + lanes


POLICIES = {
    "fs": fs_cost,
    "greedy_nc": greedy_nc_cost,
    "greedy": greedy_cost,
    "order": order_cost,
}

# policies whose cost of item j is a distinct integer congruent to j mod N: the
# simulator reads the choice off the minimum (one reduction instead of two)
INDEXED_COSTS = frozenset({"order"})

# the paper's strategy names -> (policy, placement order)
STRATEGIES = {
    "FS1": ("fs", "bottom_to_top"),
    "GRS1NC": ("greedy_nc", "bottom_to_top"),
    "GRS1": ("greedy", "bottom_to_top"),
    "GES1": ("ga", "bottom_to_top"),
    "FS2": ("fs", "top_to_bottom"),
    "GRS2NC": ("greedy_nc", "top_to_bottom"),
    "GRS2": ("greedy", "top_to_bottom"),
    "GES2": ("ga", "top_to_bottom"),
}


def check_policy(policy: str, allowed=tuple(POLICIES)) -> str:
    if policy not in allowed:
        raise ValueError(f"policy must be one of {tuple(allowed)}, got {policy!r}")
    return policy
