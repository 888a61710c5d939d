"""The physics of the baselines, written once: plain NumPy arrays and Python floats.

The baselines -- the event-by-event oracle (:mod:`.reference`), the batch-vectorised
benchmark (:mod:`.numpy_batch`) and the NumPy GA (:mod:`.ga_reference`) -- check the
engine and time it, so they import nothing of :mod:`deltasort_jax.model` or
:mod:`deltasort_jax.engine`: the model's closed forms are re-implemented here, in
the paper's words, and every baseline takes them from this module.

* eqs. 2-3: the bow path of a move across horizontal distance ``d`` climbs ``h``,
  runs across and descends, its corners blended with radius ``R_eff = min(R, d/2,
  h)``: ``S(d) = d + 2h - (4 - pi) R_eff``.
* eqs. 17-20 (re-derived): the modified trapezoidal law reaches ``v_max`` after
  ``T_a = v_max / (k a_max)`` with ``k = 1/pi + 1/2``; a path ``S`` takes
  ``S / v_max + T_a`` if ``S >= v_max T_a``, else ``2 sqrt(S / (k a_max))``.
* eq. 9: a robot leaving ``P`` meets an item at ``A`` (moving at ``-v`` in x) after
  ``tau = T(S(|A - (v tau, 0) - P|))``: by :data:`NEWTON_STEPS` Newton steps, or
  exactly by bracketing (:func:`intercept_time_exact`).
* eq. 12: the risk ``f(x)`` of the greedy cost (eq. 11).

Two families: the array functions are NumPy ufuncs, elementwise, and keep the dtype
they are given (float32 stays float32, as the benchmark needs); the ``*_scalar``
functions take and return Python floats, for the per-item loops where a NumPy call
on a scalar would cost a microsecond. Both round alike (same operations in the same
order), except where a docstring says otherwise. Units: mm, s.
"""

from __future__ import annotations

import math
from typing import Any, NamedTuple

import numpy as np
from scipy.optimize import brentq

K_MT = 1.0 / math.pi + 0.5  # k of the motion law: v(T_a) = K_MT * a_max * T_a (eq. 17 integrated)
FOUR_MINUS_PI = 4.0 - math.pi
SHORT_BOW_SLOPE = 1.0 - 0.5 * FOUR_MINUS_PI  # dS/dd where R_eff = d/2
# Newton steps of eq. 9 after the start tau_0 = T(S(|A - P|)), the one count of the
# baselines (the engine's too): at the largest belt speed the scenes allow, the
# fixed-point map contracts by <= 1/2 and items near the kinks of T(S(d)) need 5
# steps for 1e-9 s; at a few mm/s 2 steps reach 1e-12 s.
NEWTON_STEPS = 6
INTERCEPT_XTOL_S = 1e-12  # tolerance of intercept_time_exact


class MoveLaw(NamedTuple):
    """What fixes the duration of a bow move: Python floats, or 0-d arrays of one dtype.

    Fields:
        h: bow height h, mm.
        r: nominal corner radius R, mm (0 <= R <= h).
        v_max: cruise speed of the motion law, mm/s.
        a_max: peak acceleration of the motion law, mm/s^2.
    """

    h: Any
    r: Any
    v_max: Any
    a_max: Any


# ---------------------------------------------------------------------------------
# arrays: NumPy, elementwise, the dtype of the inputs kept
# ---------------------------------------------------------------------------------
def bow_length(d, h, r):
    """S(d) = d + 2h - (4 - pi) min(R, d/2, h) (eqs. 2-3).

    Args:
        d: (...) horizontal distance of the move, mm (>= 0).
        h, r: bow height and nominal corner radius, mm.
    Returns:
        (...) path length, mm.
    """
    return d + 2.0 * h - FOUR_MINUS_PI * np.minimum(np.minimum(r, 0.5 * d), h)


def bow_length_slope(d, h, r):
    """dS/dd: ``1 - (4 - pi)/2`` where ``R_eff = d/2 < min(R, h)``, else 1; (...) like ``d``."""
    d = np.asarray(d)
    return np.where(0.5 * d < np.minimum(r, h), SHORT_BOW_SLOPE, 1.0).astype(d.dtype, copy=False)


def move_time(path, v_max, a_max):
    """T(S) of the motion law (eq. 20 re-derived), s.

    Args:
        path: (...) path length S, mm (>= 0).
        v_max, a_max: cruise speed (mm/s) and peak acceleration (mm/s^2).
    Returns:
        (...) ``S / v_max + T_a`` if ``S >= v_max T_a``, else ``2 sqrt(S / (k a_max))``.
    """
    t_a = v_max / (K_MT * a_max)
    short = 2.0 * np.sqrt(np.maximum(path, 0.0) / (K_MT * a_max))
    return np.where(path >= v_max * t_a, path / v_max + t_a, short)


def move_time_slope(path, v_max, a_max):
    """dT/dS, s/mm: ``1 / v_max`` on the cruise branch, ``1 / sqrt(k a_max S)`` below it."""
    t_a = v_max / (K_MT * a_max)
    return np.where(path >= v_max * t_a, 1.0 / v_max, 1.0 / np.sqrt(K_MT * a_max * np.maximum(path, 1e-12)))


def move_duration(d, law: MoveLaw):
    """T(S(d)): duration of a bow move across horizontal distance ``d`` (...), s."""
    return move_time(bow_length(d, law.h, law.r), law.v_max, law.a_max)


def intercept_time(px, py, ax, ay, v, law: MoveLaw, steps: int = NEWTON_STEPS):
    """eq. 9 by Newton's method from ``tau_0 = T(S(|A - P|))``, for arrays of items.

    Args:
        px, py: (...) where the robot leaves from, mm.
        ax, ay: (...) the items at the decision time, mm (a float array: its dtype is
            the result's).
        v: belt speed, mm/s (items move in -x).
        law: :class:`MoveLaw`.
        steps: Newton steps after ``tau_0``.
    Returns:
        (...) tau, s; the pick point is ``(ax - v tau, ay)``.
    """
    dy2 = (ay - py) ** 2

    def distance(tau):
        x = ax - v * tau
        return x, np.sqrt((x - px) ** 2 + dy2)

    _, d = distance(np.zeros_like(ax))
    tau = move_duration(d, law)
    for _ in range(steps):
        x, d = distance(tau)
        s = bow_length(d, law.h, law.r)
        dd_dtau = np.where(d > 0, -v * (x - px) / np.where(d > 0, d, 1.0), 0.0)
        slope = move_time_slope(s, law.v_max, law.a_max) * bow_length_slope(d, law.h, law.r) * dd_dtau
        tau = tau - (move_time(s, law.v_max, law.a_max) - tau) / (slope - 1.0)
    return tau


def reachable(px, py, x, y, v, x_min, law: MoveLaw):
    """Whether each item can still be met before it crosses ``x_min``.

    eq. 9's residual ``T(S(d(tau))) - tau`` strictly decreases (a contraction), so the
    item is met inside the workspace iff the move to where it crosses ``x_min`` is
    shorter than the time it needs to get there: ``v T(S(|(x_min, y) - P|)) < x - x_min``.

    Args:
        px, py: robot position(s), mm, broadcast against the items.
        x, y: (...) items at the decision time, mm.
        v, x_min: belt speed (mm/s) and the downstream workspace limit (mm).
    Returns:
        (...) bool.
    """
    d_star = np.sqrt((x_min - px) ** 2 + (y - py) ** 2)
    return (x - x_min) > v * move_duration(d_star, law)


def entry_time(x0, v, x_max):
    """When items at ``x0`` (...) at t = 0 cross ``x_max``: 0 if inside, inf on a static belt, s."""
    gap = np.maximum(x0 - x_max, 0.0)
    if v > 0:
        return np.where(gap > 0, gap / v, 0.0)
    return np.where(gap > 0, np.inf, 0.0)


def cross_time(x0, v, x_min):
    """When items at ``x0`` (...) at t = 0 cross ``x_min``: inf on a static belt, s."""
    if v > 0:
        return (x0 - x_min) / v
    return np.full(np.shape(x0), np.inf)


def risk_f(x, x_min, f_unit, f_offset):
    """f of eq. 12 in f units: 0 for x >= 0, else ``1 / ((x - x_min) / unit + offset)``.

    The denominator is held at ``offset`` or more (it is only ever evaluated on items
    that can still be met, x > x_min, where that changes nothing).

    Args:
        x: (...) item x, mm.
        x_min: downstream workspace limit, mm; f_unit: mm per f unit; f_offset: the
            +0.2 of eq. 12, in f units.
    Returns:
        (...) f, in the dtype of ``x``.
    """
    rel = (x - x_min) / f_unit + f_offset
    return np.where(x >= 0, 0.0, 1.0 / np.maximum(rel, f_offset))


# ---------------------------------------------------------------------------------
# Python floats: the per-item loops
# ---------------------------------------------------------------------------------
def bow_length_scalar(d: float, h: float, r: float) -> float:
    """:func:`bow_length` of one move, mm."""
    return d + 2.0 * h - FOUR_MINUS_PI * min(r, 0.5 * d, h)


def move_time_scalar(path: float, v_max: float, a_max: float) -> float:
    """:func:`move_time` of one path, s."""
    t_a = v_max / (K_MT * a_max)
    if path >= v_max * t_a:
        return path / v_max + t_a
    return 2.0 * math.sqrt(max(path, 0.0) / (K_MT * a_max))


def move_time_slope_scalar(path: float, v_max: float, a_max: float) -> float:
    """:func:`move_time_slope` of one path, s/mm."""
    if path >= v_max * (v_max / (K_MT * a_max)):
        return 1.0 / v_max
    return 1.0 / math.sqrt(K_MT * a_max * max(path, 1e-12))


def move_duration_scalar(d: float, law: MoveLaw) -> float:
    """:func:`move_duration` of one move, s."""
    return move_time_scalar(bow_length_scalar(d, law.h, law.r), law.v_max, law.a_max)


def contraction_slope(v_max: float, a_max: float, h: float) -> float:
    """L = max(1 / v_max, 1 / sqrt(k a_max 2h)), s/mm: a Lipschitz constant of ``d -> T(S(d))``.

    ``dS/dd <= 1``, every bow is at least ``2h`` long and ``dT/dS`` is largest there
    (or ``1 / v_max`` on the cruise branch), so eq. 9's fixed-point map contracts with
    factor ``v L`` at belt speed ``v``.
    """
    return max(1.0 / v_max, 1.0 / math.sqrt(K_MT * a_max * 2.0 * h))


def intercept_time_scalar(px: float, py: float, ax: float, ay: float, v: float, law: MoveLaw,
                          steps: int = NEWTON_STEPS) -> float:
    """:func:`intercept_time` for one item, in Python floats.

    The distance is ``math.hypot`` here (``sqrt`` of the sum of squares in the array
    form): the two may differ in the last bit.
    """
    h, r, v_max, a_max = law

    def g_and_slope(tau: float) -> tuple[float, float]:
        x = ax - v * tau
        d = math.hypot(x - px, ay - py)
        s = bow_length_scalar(d, h, r)
        dd_dtau = -v * (x - px) / d if d > 0 else 0.0
        slope_s = SHORT_BOW_SLOPE if 0.5 * d < min(r, h) else 1.0
        return move_time_scalar(s, v_max, a_max), move_time_slope_scalar(s, v_max, a_max) * slope_s * dd_dtau

    tau, _ = g_and_slope(0.0)
    for _ in range(steps):
        g, dg = g_and_slope(tau)
        tau = tau - (g - tau) / (dg - 1.0)
    return tau


def intercept_time_exact(px: float, py: float, ax: float, ay: float, v: float, law: MoveLaw,
                         xtol_s: float = INTERCEPT_XTOL_S) -> float:
    """eq. 9 by bracketing: tau with ``tau = T(S(|(ax - v tau, ay) - P|))``, to ``xtol_s``.

    ``F(tau) = tau - T(S(d(tau)))`` is negative at 0 (every move climbs 2h > 0) and
    increasing. Since ``|d'(tau)| <= v``, ``T(S(d(tau)))`` is Lipschitz with ``v L``
    (:func:`contraction_slope`), so the root lies in ``[g0 / (1 + vL), g0 / (1 - vL)]``
    with ``g0 = T(S(d(0)))``; the bracket is checked, and widened by doubling if ever
    needed, then :func:`scipy.optimize.brentq` solves it. The item moves on an
    unbounded belt here: whether the pick point lies in the workspace is the
    caller's question.

    Args:
        px, py: where the robot leaves from, mm; ax, ay: the item at the decision time.
        v: belt speed, mm/s; law: :class:`MoveLaw` (Python floats).
    Returns:
        tau, s.
    """
    dy2 = (ay - py) ** 2

    def f(tau: float) -> float:
        d = math.sqrt((ax - v * tau - px) ** 2 + dy2)
        return tau - move_duration_scalar(d, law)

    g0 = -f(0.0)
    if v == 0.0:
        return g0
    lip = v * contraction_slope(law.v_max, law.a_max, law.h)
    lo, hi = g0 / (1.0 + lip), (g0 / (1.0 - lip) if lip < 1.0 else 2.0 * g0)
    lo, hi = lo * (1.0 - 1e-9), hi * (1.0 + 1e-9)
    if f(lo) > 0.0:  # pragma: no cover - the bound above makes this impossible
        lo = 0.0
    for _ in range(200):
        if f(hi) >= 0.0:
            break
        lo, hi = hi, 2.0 * hi
    else:  # pragma: no cover - only for belt speeds outside the validated range
        raise ValueError(f"eq. 9 has no solution at belt_speed_mm_s = {v}")
    return brentq(f, lo, hi, xtol=xtol_s, rtol=4 * np.finfo(float).eps, maxiter=500)


def risk_f_scalar(x: float, x_min: float, f_unit: float, f_offset: float) -> float:
    """:func:`risk_f` of one item."""
    if x >= 0.0:
        return 0.0
    return 1.0 / max((x - x_min) / f_unit + f_offset, f_offset)
