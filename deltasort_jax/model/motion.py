"""Bow-shaped paths, the modified trapezoidal motion law, and moving-item interception.

This module is the engine's one source of the physics: every other engine module
(the step, the policies, the bounds, the trajectories, the scene's derived numbers)
calls it, and nothing here imports the rest of the package. Every function is pure
``jax.numpy``, elementwise over its array arguments, so it can be ``vmap``ped or
broadcast freely (:func:`contraction_slope` also takes plain Python floats). Units:
mm, s; items move in -x at the belt speed.

Paper references (Zhang et al. 2018) and the project's fixes (``docs/model.md#errata``; the
model in ``#bow-geometry``, ``#motion-law``, ``#interception``):

* eqs. 2-3, Fig. 8: bow path length ``S(d) = d + 2h - (4 - pi) R`` with the corner
  radius shrunk to ``R_eff = min(R, d/2)`` for short moves.
* eq. 17: modified trapezoidal acceleration (sine rise T/8, constant T/4, cosine
  through zero T/4, constant -a_max T/4, return T/8); eq. 17's ``4 pi / 8`` is
  ``4 pi / T``. Integrating it over the acceleration half gives
  ``v(T/2) = k a_max T/2`` with ``k = 1/pi + 1/2``.
* eqs. 19-20 (garbled in print), re-derived: the acceleration phase to ``v_max`` lasts
  ``T_a = v_max / (k a_max)`` and covers ``v_max T_a / 2``; a path of length ``S``
  takes ``S / v_max + T_a`` if ``S >= v_max T_a`` and ``2 sqrt(S / (k a_max))``
  otherwise (``v_max`` not reached, same peak acceleration).
* eq. 9: the robot leaves ``P`` at ``t0`` and meets the item where it will be:
  ``tau = T_move(S(|A(t0 + tau) - P|))``, solved by :data:`INTERCEPT_NEWTON_STEPS`
  Newton steps. The map is a contraction with factor ``v L`` (``L`` of
  :func:`contraction_slope`), which the scene keeps <= 1/2.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp

MT_K = 1.0 / math.pi + 0.5  # k of the motion law: v(T/2) = MT_K * a_max * T/2
_FOUR_MINUS_PI = 4.0 - math.pi
# Newton steps of eq. 9 after the start tau_0 = T(|A - P|) (see intercept_time).
INTERCEPT_NEWTON_STEPS = 6


# ---------------------------------------------------------------------------------
# geometry of the bow (eqs. 2-3)
# ---------------------------------------------------------------------------------
def effective_corner_radius(d, h_mm, corner_radius_mm):
    """R_eff = min(R, d/2, h): the blend must fit the horizontal run and the climb."""
    return jnp.minimum(jnp.minimum(corner_radius_mm, 0.5 * d), h_mm)


def bow_path_length(d, h_mm, corner_radius_mm):
    """Length of the bow path (up h, across d, down h, corners blended), eqs. 2-3.

    Args:
        d: horizontal distance between start and end point, mm (>= 0).
        h_mm: bow height h.
        corner_radius_mm: nominal corner radius R (0 <= R <= h).
    Returns:
        S = d + 2h - (4 - pi) R_eff, mm.
    """
    r = effective_corner_radius(d, h_mm, corner_radius_mm)
    return d + 2.0 * h_mm - _FOUR_MINUS_PI * r


def bow_path_length_slope(d, h_mm, corner_radius_mm):
    """dS/dd: 1 where the full radius fits, 1 - (4 - pi)/2 where R_eff = d/2."""
    return jnp.where(0.5 * d < jnp.minimum(corner_radius_mm, h_mm), 1.0 - 0.5 * _FOUR_MINUS_PI, 1.0)


def bow_segments(d, h_mm, corner_radius_mm):
    """Arc lengths at which the bow's five segments end (the last one ends at S).

    The bow climbs ``h - R``, turns a quarter arc of radius ``R``, runs ``d - 2R``
    across, turns a second quarter arc and descends ``h - R``, with ``R = R_eff`` of
    :func:`effective_corner_radius`.

    Args:
        d: (...,) horizontal distance of the move, mm (>= 0).
        h_mm: bow height h.
        corner_radius_mm: nominal corner radius R.
    Returns:
        (b1, b2, b3, b4), each shaped like ``d``, mm: the end of the climb, of the
        first arc, of the horizontal run and of the second arc.
    """
    r = effective_corner_radius(d, h_mm, corner_radius_mm)
    l_arc = 0.5 * math.pi * r
    b1 = h_mm - r
    b2 = b1 + l_arc
    # (b2 + d) - 2R, in this order: the joint-peak sampler of robot/trajectory.py places
    # its samples by these points, and for short moves (d = 2 R_eff, no horizontal run)
    # the rounding decides on which side of b2 the third point falls
    b3 = b2 + d - 2.0 * r
    return b1, b2, b3, b3 + l_arc


def bow_point(s, start_xy, end_xy, z0_mm, h_mm, corner_radius_mm):
    """Point at arc length ``s`` along the bow from ``start_xy`` to ``end_xy``.

    The path lies in the vertical plane through both points: straight up ``h - R``,
    quarter arc of radius ``R``, straight across ``d - 2R``, quarter arc, straight
    down ``h - R`` (with ``R = R_eff``; break points of :func:`bow_segments`). The
    working plane is at ``z0_mm``.

    Args:
        s: (...,) arc length, mm, clipped to [0, S].
        start_xy, end_xy: (2,) points in the working plane.
    Returns:
        (..., 3) x, y, z in mm.
    """
    start_xy = jnp.asarray(start_xy)
    end_xy = jnp.asarray(end_xy)
    delta = end_xy - start_xy
    d = jnp.sqrt(jnp.sum(delta**2))
    safe_d = jnp.where(d > 0, d, 1.0)
    u = jnp.where(d > 0, delta / safe_d, jnp.array([1.0, 0.0], dtype=delta.dtype))
    r = effective_corner_radius(d, h_mm, corner_radius_mm)
    s = jnp.clip(s, 0.0, bow_path_length(d, h_mm, corner_radius_mm))
    b1, b2, b3, b4 = bow_segments(d, h_mm, corner_radius_mm)
    safe_r = jnp.where(r > 0, r, 1.0)
    phi1 = jnp.clip((s - b1) / safe_r, 0.0, 0.5 * math.pi)
    phi2 = jnp.clip((s - b3) / safe_r, 0.0, 0.5 * math.pi)
    top = z0_mm + h_mm
    # horizontal offset along u and height, per segment
    off = jnp.select(
        [s <= b1, s <= b2, s <= b3, s <= b4],
        [jnp.zeros_like(s), r * (1.0 - jnp.cos(phi1)), r + (s - b2), d - r + r * jnp.sin(phi2)],
        d,
    )
    z = jnp.select(
        [s <= b1, s <= b2, s <= b3, s <= b4],
        [z0_mm + s, top - r + r * jnp.sin(phi1), jnp.full_like(s, top), top - r + r * jnp.cos(phi2)],
        top - r - (s - b4),  # the descent starts below the second arc
    )
    xy = start_xy + off[..., None] * u
    return jnp.concatenate([xy, z[..., None]], axis=-1)


# ---------------------------------------------------------------------------------
# modified trapezoidal motion law (eqs. 17-20, fixed)
# ---------------------------------------------------------------------------------
def accel_phase_time(v_max_mm_s, a_max_mm_s2):
    """T_a = v_max / (k a_max): time to reach v_max (half of eq. 19's T)."""
    return v_max_mm_s / (MT_K * a_max_mm_s2)


def modified_trapezoid_duration(path_mm, v_max_mm_s, a_max_mm_s2):
    """Duration of a move of length ``path_mm`` (eq. 20, re-derived).

    ``S / v_max + T_a`` if the cruise speed is reached (``S >= v_max T_a``), else
    ``2 sqrt(S / (k a_max))``.
    """
    t_a = accel_phase_time(v_max_mm_s, a_max_mm_s2)
    long_move = path_mm >= v_max_mm_s * t_a
    short = 2.0 * jnp.sqrt(jnp.maximum(path_mm, 0.0) / (MT_K * a_max_mm_s2))
    return jnp.where(long_move, path_mm / v_max_mm_s + t_a, short)


def modified_trapezoid_duration_slope(path_mm, v_max_mm_s, a_max_mm_s2):
    """dT/dS (continuous: 1 / v_max at the switch point)."""
    t_a = accel_phase_time(v_max_mm_s, a_max_mm_s2)
    long_move = path_mm >= v_max_mm_s * t_a
    safe = jnp.maximum(path_mm, 1e-12)
    return jnp.where(long_move, 1.0 / v_max_mm_s, 1.0 / jnp.sqrt(MT_K * a_max_mm_s2 * safe))


def contraction_slope(v_max_mm_s, a_max_mm_s2, h_mm):
    """L = max(1 / v_max, 1 / sqrt(k a_max 2h)), s/mm: a Lipschitz constant of
    ``d -> T(S(d))``.

    ``dS/dd <= 1`` (eqs. 2-3) and every bow is at least ``S >= 2h`` long; the motion
    law's ``dT/dS`` is ``1 / v_max`` on the cruise branch and ``1 / sqrt(k a_max S) <=
    1 / sqrt(k a_max 2h)`` on the short one. So eq. 9's fixed-point map
    ``tau -> T(S(|A(t0 + tau) - P|))`` contracts with factor ``v L`` at belt speed
    ``v`` (the scene's largest belt speed is ``0.5 / L``), and a move's duration
    changes by at most ``L`` s per mm its end point moves.

    Args:
        v_max_mm_s, a_max_mm_s2, h_mm: the motion law and the bow height: Python
            numbers (the scene's derived numbers: a Python float, in float64), or
            arrays (``jax.numpy``, elementwise, traceable).
    Returns:
        L in s/mm, broadcast over the arguments.
    """
    if all(isinstance(a, (int, float)) for a in (v_max_mm_s, a_max_mm_s2, h_mm)):
        return max(1.0 / v_max_mm_s, 1.0 / math.sqrt(MT_K * a_max_mm_s2 * 2.0 * h_mm))
    return jnp.maximum(1.0 / v_max_mm_s, 1.0 / jnp.sqrt(MT_K * a_max_mm_s2 * 2.0 * h_mm))


def _accel_half(u, t_a, a_max):
    """s, v, a, jerk of the acceleration half (duration t_a, peak accel a_max)."""
    w = 2.0 * math.pi / t_a  # the 4 pi / T of eq. 17 with T = 2 t_a
    q1, q3 = 0.25 * t_a, 0.75 * t_a
    u1 = u
    u2 = u - q1
    u3 = u - q3
    s1 = (a_max / w) * (q1 - 1.0 / w)
    s2 = s1 + (a_max / w) * (0.5 * t_a) + a_max * t_a**2 / 8.0
    v2 = a_max / w + a_max * 0.5 * t_a
    seg1, seg2 = u <= q1, u <= q3
    s = jnp.where(
        seg1,
        (a_max / w) * (u1 - jnp.sin(w * u1) / w),
        jnp.where(
            seg2,
            s1 + (a_max / w) * u2 + 0.5 * a_max * u2**2,
            s2 + v2 * u3 + (a_max / w**2) * (1.0 - jnp.cos(w * u3)),
        ),
    )
    v = jnp.where(
        seg1,
        (a_max / w) * (1.0 - jnp.cos(w * u1)),
        jnp.where(seg2, a_max / w + a_max * u2, v2 + (a_max / w) * jnp.sin(w * u3)),
    )
    a = jnp.where(seg1, a_max * jnp.sin(w * u1), jnp.where(seg2, a_max, a_max * jnp.cos(w * u3)))
    j = jnp.where(
        seg1, a_max * w * jnp.cos(w * u1), jnp.where(seg2, 0.0, -a_max * w * jnp.sin(w * u3))
    )
    return s, v, a, j


def modified_trapezoid_profile(t, path_mm, v_max_mm_s, a_max_mm_s2):
    """Position, speed, acceleration and jerk along a move of length ``path_mm``.

    Args:
        t: (...,) time since the move's start, s (clipped to [0, duration]).
        path_mm: path length S of the move.
    Returns:
        (s, v, a, jerk) in mm, mm/s, mm/s^2, mm/s^3, each shaped like ``t``.
    """
    t_a_full = accel_phase_time(v_max_mm_s, a_max_mm_s2)
    reaches = path_mm >= v_max_mm_s * t_a_full
    t_a = jnp.where(reaches, t_a_full, jnp.sqrt(jnp.maximum(path_mm, 1e-30) / (MT_K * a_max_mm_s2)))
    v_peak = MT_K * a_max_mm_s2 * t_a
    duration = modified_trapezoid_duration(path_mm, v_max_mm_s, a_max_mm_s2)
    t_cruise = duration - 2.0 * t_a
    t = jnp.clip(t, 0.0, duration)
    sa, va, aa, ja = _accel_half(jnp.minimum(t, t_a), t_a, a_max_mm_s2)
    back = jnp.clip(duration - t, 0.0, t_a)
    sd, vd, ad, jd = _accel_half(back, t_a, a_max_mm_s2)
    in_acc = t <= t_a
    in_cruise = t <= t_a + t_cruise
    s = jnp.where(
        in_acc, sa, jnp.where(in_cruise, 0.5 * v_peak * t_a + v_peak * (t - t_a), path_mm - sd)
    )
    v = jnp.where(in_acc, va, jnp.where(in_cruise, v_peak, vd))
    a = jnp.where(in_acc, aa, jnp.where(in_cruise, 0.0, -ad))
    j = jnp.where(in_acc, ja, jnp.where(in_cruise, 0.0, jd))
    return s, v, a, j


# ---------------------------------------------------------------------------------
# moves and interception (eq. 9)
# ---------------------------------------------------------------------------------
def move_duration(d, params):
    """Duration of a bow move across horizontal distance ``d`` (mm), with ``params``'
    h, R, v_max and a_max (a :class:`deltasort_jax.model.scene.Params`)."""
    s = bow_path_length(d, params.h_mm, params.corner_radius_mm)
    return modified_trapezoid_duration(s, params.v_max_mm_s, params.a_max_mm_s2)


def entry_time(x0, params):
    """When an item at ``x0`` at t = 0 crosses ``x_max`` (enters the workspace), s.

    Args:
        x0: (...,) item x at t = 0, mm.
        params: :class:`deltasort_jax.model.scene.Params` (belt speed, x_max).
    Returns:
        (...,) ``(x0 - x_max) / v``; 0 if the item is already inside, inf if it is
        outside on a static belt.
    """
    v = params.belt_speed_mm_s
    gap = jnp.maximum(x0 - params.x_max_mm, 0.0)
    return jnp.where(gap > 0, gap / jnp.where(v > 0, v, 1.0) + jnp.where(v > 0, 0.0, jnp.inf), 0.0)


def cross_time(x0, params):
    """When an item at ``x0`` at t = 0 crosses ``x_min`` (leaves the workspace), s.

    Args:
        x0: (...,) item x at t = 0, mm.
        params: :class:`deltasort_jax.model.scene.Params` (belt speed, x_min).
    Returns:
        (...,) ``(x0 - x_min) / v``; inf on a static belt.
    """
    v = params.belt_speed_mm_s
    return jnp.where(v > 0, (x0 - params.x_min_mm) / jnp.where(v > 0, v, 1.0), jnp.inf)


def _distance(ax, ay, px, py):
    return jnp.sqrt((ax - px) ** 2 + (ay - py) ** 2)


def intercept_time(from_xy, item_xy, params, iterations: int = INTERCEPT_NEWTON_STEPS, early_exit: bool = False,
                   rolled: bool = False):
    """Solve eq. 9: the move time ``tau`` to meet an item moving at -belt_speed in x.

    Args:
        from_xy: (2,) where the robot leaves from, at the decision time.
        item_xy: (2,) the item's position at the decision time.
        params: :class:`Params` (belt speed, h, R, v_max, a_max).
        iterations: Newton steps after the start ``tau_0 = T(|A - P|)``
            (:data:`INTERCEPT_NEWTON_STEPS` = 6, the engine's one count). Validation
            keeps the fixed-point map a contraction with factor <= 1/2; at belt
            speeds of a few mm/s the factor is ~1e-3 and 2 steps reach 1e-12 s; at the
            largest allowed speed, items near the kinks of T(S(d)) need 5 steps for
            1e-9 s (tests/test_motion.py), so 6 are taken. Fewer steps are only for
            approximations that say so (the smoothed simulator of the lambda study).
        early_exit: (static) stop once a step changes no lane (a ``lax.while_loop``):
            tau is then a fixed point of the update, so the remaining steps would return
            it bit for bit; at a few mm/s two or three steps reach it instead of six.
        rolled: (static) the same ``iterations`` steps as a ``lax.fori_loop`` instead of
            unrolled: the same values (checked bit for bit on the look-ahead planners'
            one-shot instances), a program with one copy of the step, for callers that
            inline eq. 9 many times (the subset DP's layers): about 20 % less compile time.
    Returns:
        tau in s; the pick point is ``item_xy - (belt_speed * tau, 0)``.
    """
    px, py = from_xy[0], from_xy[1]
    ax, ay = item_xy[0], item_xy[1]
    v = params.belt_speed_mm_s

    def g_and_slope(tau):
        x = ax - v * tau
        d = _distance(x, ay, px, py)
        s = bow_path_length(d, params.h_mm, params.corner_radius_mm)
        g = modified_trapezoid_duration(s, params.v_max_mm_s, params.a_max_mm_s2)
        dd_dtau = jnp.where(d > 0, -v * (x - px) / jnp.where(d > 0, d, 1.0), 0.0)
        dg = (
            modified_trapezoid_duration_slope(s, params.v_max_mm_s, params.a_max_mm_s2)
            * bow_path_length_slope(d, params.h_mm, params.corner_radius_mm)
            * dd_dtau
        )
        return g, dg

    def newton(tau):
        g, dg = g_and_slope(tau)
        return tau - (g - tau) / (dg - 1.0)

    tau, _ = g_and_slope(jnp.zeros_like(ax))
    if early_exit:
        def body(state):
            k, tau, _ = state
            new = newton(tau)
            return k + 1, new, jnp.any(new != tau)

        state = (jnp.zeros((), jnp.int32), tau, jnp.array(True))
        return jax.lax.while_loop(lambda st: (st[0] < iterations) & st[2], body, state)[1]
    if rolled:
        return jax.lax.fori_loop(0, iterations, lambda _, tau: newton(tau), tau)
    for _ in range(iterations):
        tau = newton(tau)
    return tau


def longest_path_within(tau, v_max_mm_s, a_max_mm_s2):
    """Inverse of :func:`modified_trapezoid_duration`: the longest path a move covers
    in ``tau`` seconds (``v_max (tau - T_a)`` if ``tau >= 2 T_a``, else
    ``k a_max tau^2 / 4``)."""
    t_a = accel_phase_time(v_max_mm_s, a_max_mm_s2)
    return jnp.where(tau >= 2.0 * t_a, v_max_mm_s * (tau - t_a), 0.25 * MT_K * a_max_mm_s2 * tau * tau)


def longest_distance_for_path(path_mm, h_mm, corner_radius_mm):
    """Inverse of :func:`bow_path_length` in ``d`` (S(d) is strictly increasing)."""
    r = jnp.minimum(corner_radius_mm, h_mm)
    q = path_mm - 2.0 * h_mm  # = d - (4 - pi) min(r, d/2)
    slope_short = 1.0 - 0.5 * _FOUR_MINUS_PI
    return jnp.where(q < 2.0 * r * slope_short, q * (1.0 / slope_short), q + _FOUR_MINUS_PI * r)


def reachable(from_xy, item_x, item_y, params):
    """Whether each item can still be met inside the workspace (pick x > x_min).

    With ``h(tau) = T(S(d(tau))) - tau`` strictly decreasing (contraction), the
    intercept happens before the item reaches ``x_min`` iff the move to the point
    where the item crosses ``x_min`` is shorter than the time the item needs to get
    there: ``T(S(|(x_min, y) - P|)) * v < x - x_min`` (:func:`reachable_direct`).
    Since T and S are strictly increasing, this is ``|(x_min, y) - P| < d_lim`` with
    ``d_lim = S^-1(T^-1((x - x_min) / v))``, compared squared: no square root, no
    iteration, one pass over the items (the hot path of every step).

    Args:
        from_xy: (2,) robot position at the decision time.
        item_x, item_y: (N,) item positions at the decision time.
    Returns:
        (N,) bool.
    """
    v = params.belt_speed_mm_s
    gap = item_x - params.x_min_mm
    inv_v = jnp.where(v > 0, 1.0 / jnp.where(v > 0, v, 1.0), jnp.inf)
    tau = jnp.where(gap > 0, gap * inv_v, 0.0)
    d_lim = longest_distance_for_path(
        longest_path_within(tau, params.v_max_mm_s, params.a_max_mm_s2), params.h_mm,
        params.corner_radius_mm,
    )
    d2 = (params.x_min_mm - from_xy[0]) ** 2 + (item_y - from_xy[1]) ** 2
    return (gap > 0) & (d_lim > 0) & (d2 < d_lim * d_lim)


def _move_time_to_x_min(from_xy, item_y, params):
    """T* = T(S(|(x_min, y) - P|)): the move to where an item at y crosses x_min."""
    return move_duration(_distance(params.x_min_mm, item_y, from_xy[0], from_xy[1]), params)


def meet_deadline(from_xy, item_x0, item_y, params):
    """The latest decision time at which each item can still be met inside the
    workspace by a robot leaving ``from_xy``, on the clock where the item is at
    ``item_x0`` at t = 0: reachable at ``t`` iff ``t < deadline``.

    This is :func:`reachable_direct` solved for the decision time: the item at
    ``x = x0 - v t`` is met before ``x_min`` iff ``x - x_min > v T*`` with
    ``T* = T(S(|(x_min, y) - P|))``, i.e. ``t < (x0 - x_min) / v - T*``. It depends
    on the item and the robot's position only, not on the time, so the simulator
    tabulates it once per beat for every position the robot can leave from (O and
    the slots) and each step's reachability test is one comparison per item.
    A static belt gives +inf (every item inside stays reachable); an item at or past
    ``x_min`` gives -inf.

    Args:
        from_xy: (2, ...) robot position(s), broadcast against the items.
        item_x0, item_y: (...) item positions at t = 0.
    Returns:
        deadline in s, shaped like the broadcast of the inputs.
    """
    v = params.belt_speed_mm_s
    t_star = _move_time_to_x_min(from_xy, item_y, params)
    gap = item_x0 - params.x_min_mm
    inv_v = jnp.where(v > 0, 1.0 / jnp.where(v > 0, v, 1.0), jnp.inf)
    return jnp.where(gap > 0, gap * inv_v - t_star, -jnp.inf)


def reach_margin(from_xy, item_x, item_y, params):
    """How far (mm) each item is from its last reachable position:
    ``x - x_min - v T(S(|(x_min, y) - P|))``, > 0 iff it can still be met before
    ``x_min`` (the inequality of :func:`reachable_direct`, as a distance; the soft
    step of :mod:`deltasort_jax.engine.soft` takes its logistic).

    Args:
        from_xy: (2,) robot position P, mm.
        item_x, item_y: (N,) item positions now, mm.
    Returns:
        (N,) mm.
    """
    return (item_x - params.x_min_mm) - params.belt_speed_mm_s * _move_time_to_x_min(from_xy, item_y, params)


def reachable_direct(from_xy, item_x, item_y, params):
    """:func:`reachable` written as the comparison of move and arrival times."""
    t_star = _move_time_to_x_min(from_xy, item_y, params)
    return (item_x - params.x_min_mm) > params.belt_speed_mm_s * t_star
