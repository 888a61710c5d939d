"""The physics of one move: the modified trapezoid law (eq. 17, integrated numerically),
bow paths (eqs. 2-3), and interception of a moving item (eq. 9)."""

from __future__ import annotations

import functools
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from deltasort_jax.baselines import physics
from deltasort_jax.model.motion import (
    INTERCEPT_NEWTON_STEPS,
    MT_K,
    accel_phase_time,
    bow_path_length,
    bow_path_length_slope,
    bow_point,
    bow_segments,
    contraction_slope,
    cross_time,
    entry_time,
    intercept_time,
    modified_trapezoid_duration,
    modified_trapezoid_duration_slope,
    modified_trapezoid_profile,
    move_duration,
    reachable,
)
from deltasort_jax.model.scene import Scene, make_params

V_MAX = 5000.0
A_MAX = 101655.9


def _cumtrapz(y, t):
    out = np.zeros_like(y)
    out[1:] = np.cumsum(0.5 * (y[1:] + y[:-1]) * np.diff(t))
    return out


def _eq17_acceleration(t, T, a_max):
    """eq. 17 over one accelerate-decelerate period [0, T] (last segment 4 pi / T)."""
    w = 4.0 * np.pi / T
    return np.select(
        [t <= T / 8, t <= 3 * T / 8, t <= 5 * T / 8, t <= 7 * T / 8, t <= T],
        [a_max * np.sin(w * t), np.full_like(t, a_max), a_max * np.cos(w * (t - 3 * T / 8)),
         np.full_like(t, -a_max), -a_max * np.cos(w * (t - 7 * T / 8))],
        0.0,
    )


def _numerical_move(path_mm, v_max=V_MAX, a_max=A_MAX, n=400_001):
    """Acceleration of a whole move built from eq. 17 alone: its first half (to v_max,
    or to the peak speed of a short move), a cruise, its second half; then integrated
    twice with the trapezoid rule."""
    t_a = v_max / (MT_K * a_max)
    if path_mm < v_max * t_a:  # short move: v_max not reached, same peak acceleration
        t_a = np.sqrt(path_mm / (MT_K * a_max))
        cruise = 0.0
    else:
        cruise = (path_mm - v_max * t_a) / v_max
    total = 2 * t_a + cruise
    t = np.linspace(0.0, total, n)
    a = np.where(t <= t_a, _eq17_acceleration(t, 2 * t_a, a_max),
                 np.where(t <= t_a + cruise, 0.0, _eq17_acceleration(t - cruise, 2 * t_a, a_max)))
    v = _cumtrapz(a, t)
    s = _cumtrapz(v, t)
    return t, a, v, s, t_a, total


@pytest.mark.parametrize("path_mm", [950.0, 301.0, 120.0, 1.0])
def test_modified_trapezoid__integrated_eq17_reaches_S_at_rest(path_mm):
    t, a, v, s, t_a, total = _numerical_move(path_mm)
    dt = t[1] - t[0]
    v_peak = MT_K * A_MAX * t_a
    assert v_peak <= V_MAX * (1 + 1e-12)
    assert abs(v.max() - v_peak) < 1e-6 * v_peak  # k = 1/pi + 1/2: v(T_a) = k a_max T_a
    assert abs(v[-1]) < 1e-6 * v_peak  # ends at rest
    assert abs(s[-1] - path_mm) < 1e-6 * path_mm  # ends at S
    assert np.max(np.abs(np.diff(v))) <= A_MAX * dt * (1 + 1e-9)  # v continuous
    jerk = np.gradient(a, t)
    peak = 2 * np.pi * A_MAX / t_a  # 4 pi a_max / T with T = 2 T_a
    assert np.max(np.abs(np.diff(a))) <= peak * dt * (1 + 1e-6)  # a continuous
    assert abs(np.max(np.abs(jerk)) - peak) < 1e-3 * peak
    # the closed-form duration is where the integrated move comes to rest at S
    dur = float(modified_trapezoid_duration(jnp.float64(path_mm), V_MAX, A_MAX))
    assert dur == pytest.approx(total, rel=1e-12)


@pytest.mark.parametrize("path_mm", [950.0, 301.0, 120.0, 1.0])
def test_modified_trapezoid_profile__matches_eq17_and_its_integrals(path_mm):
    t, a_num, v_num, s_num, t_a, total = _numerical_move(path_mm)
    s, v, a, j = (np.asarray(q) for q in modified_trapezoid_profile(jnp.asarray(t), path_mm, V_MAX, A_MAX))
    v_peak = MT_K * A_MAX * t_a
    np.testing.assert_allclose(a, a_num, atol=1e-9 * A_MAX)
    np.testing.assert_allclose(v, v_num, atol=1e-6 * v_peak)
    np.testing.assert_allclose(s, s_num, atol=1e-6 * path_mm)
    # internal consistency: v = ds/dt, a = dv/dt, jerk = da/dt (numerically)
    np.testing.assert_allclose(_cumtrapz(v, t), s, atol=1e-6 * path_mm)
    np.testing.assert_allclose(_cumtrapz(a, t), v, atol=1e-6 * v_peak)
    np.testing.assert_allclose(_cumtrapz(j, t), a, atol=1e-4 * A_MAX)
    assert np.max(np.abs(j)) == pytest.approx(2 * np.pi * A_MAX / t_a, rel=1e-4)
    assert np.max(np.abs(a)) == pytest.approx(A_MAX, rel=1e-6)


@pytest.mark.parametrize("path_mm", [950.0, 301.0, 120.0, 1.0])
def test_modified_trapezoid_profile__ends_at_S_exactly_at_the_closed_form_duration(path_mm):
    dur = float(modified_trapezoid_duration(jnp.float64(path_mm), V_MAX, A_MAX))
    ts = jnp.asarray([0.0, dur * 0.99, dur, dur * 1.5])
    s, v, a, _ = (np.asarray(q) for q in modified_trapezoid_profile(ts, path_mm, V_MAX, A_MAX))
    assert s[0] == 0.0 and v[0] == 0.0
    assert s[1] < path_mm
    assert s[2] == pytest.approx(path_mm, rel=1e-12) and abs(v[2]) < 1e-9 * V_MAX
    assert s[3] == pytest.approx(path_mm, rel=1e-12) and v[3] == pytest.approx(0.0, abs=1e-9)
    grid = jnp.linspace(0.0, dur, 5001)
    s_grid, v_grid, _, _ = (np.asarray(q) for q in modified_trapezoid_profile(grid, path_mm, V_MAX, A_MAX))
    assert np.all(np.diff(s_grid) >= 0) and np.all(v_grid >= -1e-9)


def test_modified_trapezoid_duration__is_continuous_and_increasing_at_the_switch():
    t_a = V_MAX / (MT_K * A_MAX)
    s_switch = V_MAX * t_a
    s = jnp.asarray(s_switch * np.array([1 - 1e-9, 1.0, 1 + 1e-9]))
    d = np.asarray(modified_trapezoid_duration(s, V_MAX, A_MAX))
    assert d[1] == pytest.approx(2 * t_a, rel=1e-12)
    assert np.all(np.diff(d) > 0) and abs(d[2] - d[0]) < 1e-9
    grid = jnp.linspace(0.0, 3 * s_switch, 10_001)
    assert np.all(np.diff(np.asarray(modified_trapezoid_duration(grid, V_MAX, A_MAX))) > 0)


# ---------------------------------------------------------------------------------
# bow paths (eqs. 2-3)
# ---------------------------------------------------------------------------------
def test_bow_path_length__shrinks_the_corner_radius_to_half_d_below_2R():
    h, r = 150.0, 50.0
    d = np.array([0.0, 10.0, 60.0, 99.0, 100.0, 250.0, 800.0])
    got = np.asarray(bow_path_length(jnp.asarray(d), h, r))
    want = d + 2 * h - (4 - np.pi) * np.minimum(r, d / 2)
    np.testing.assert_allclose(got, want, rtol=1e-14)
    assert got[0] == 2 * h  # straight up and down: no corner at all


def test_bow_path_length__is_continuous_and_increasing_in_d():
    h, r = 150.0, 50.0
    eps = 1e-9
    left, mid, right = np.asarray(bow_path_length(jnp.asarray([2 * r - eps, 2 * r, 2 * r + eps]), h, r))
    assert abs(right - left) < 1e-8 and left < mid < right
    d = jnp.linspace(0.0, 1000.0, 20_001)
    assert np.all(np.diff(np.asarray(bow_path_length(d, h, r))) > 0)


def test_bow_path_length__corner_radius_is_capped_by_h():
    # R_eff = min(R, d/2, h): with R = h the blend takes the whole climb
    s = float(bow_path_length(jnp.float64(500.0), 150.0, 150.0))
    assert s == pytest.approx(500.0 + 300.0 - (4 - np.pi) * 150.0)


@pytest.mark.parametrize(
    ("start", "end", "r"),
    [((0.0, 0.0), (300.0, -200.0), 50.0), ((-120.0, 40.0), (-100.0, 10.0), 50.0),
     ((10.0, 10.0), (10.0, 10.0), 50.0), ((0.0, 0.0), (400.0, 0.0), 0.0),
     ((0.0, 0.0), (0.0, 500.0), 150.0)],
)
def test_bow_point__arc_length_and_endpoints_match_S(start, end, r):
    h, z0 = 150.0, -850.0
    d = math.dist(start, end)
    total = float(bow_path_length(jnp.float64(d), h, r))
    s = jnp.linspace(0.0, total, 40_001)
    pts = np.asarray(bow_point(s, jnp.asarray(start), jnp.asarray(end), z0, h, r))
    np.testing.assert_allclose(pts[0], [*start, z0], atol=1e-9)
    np.testing.assert_allclose(pts[-1], [*end, z0], atol=1e-9)
    seg = np.linalg.norm(np.diff(pts, axis=0), axis=1)
    step = total / 40_000
    # chords are exact on straight parts, 1e-9 short on arcs; a sharp corner (R = 0)
    # cuts at most one step's worth per corner
    assert seg.sum() == pytest.approx(total, rel=1e-6, abs=0.0 if r > 0 else 2 * step)
    if r > 0:
        np.testing.assert_allclose(seg, step, rtol=1e-4)  # unit speed in s
    assert pts[:, 2].max() == pytest.approx(z0 + h, abs=1e-9)
    assert pts[:, 2].min() >= z0 - 1e-9
    if d > 0:  # stays in the vertical plane through both points
        u = (np.asarray(end) - np.asarray(start)) / d
        off = pts[:, :2] - np.asarray(start)
        np.testing.assert_allclose(off[:, 0] * u[1] - off[:, 1] * u[0], 0.0, atol=1e-9)


# ---------------------------------------------------------------------------------
# interception (eq. 9) and reachability
# ---------------------------------------------------------------------------------
def _law(scene):
    """The baselines' independent closed forms (deltasort_jax.baselines.physics) for a scene."""
    return physics.MoveLaw(scene.h_mm, scene.corner_radius_mm, scene.v_max_mm_s, scene.a_max_mm_s2)


def _move_time64(d, scene):
    return physics.move_duration_scalar(d, _law(scene))


def _brentq_tau(p_xy, a_xy, v, scene):
    return physics.intercept_time_exact(*p_xy, *a_xy, v, _law(scene), xtol_s=1e-13)


def _random_points(rng, n):
    p = rng.uniform(-400.0, 400.0, (n, 2))
    a = np.c_[rng.uniform(-400.0, 400.0, n), rng.uniform(-375.0, -75.0, n)]
    # items close to the robot: the kinks of S(d) at d = 2R and of T(S) at v_max T_a
    near = n // 4
    a[:near] = p[:near] + rng.normal(0.0, 1.0, (near, 2)) * rng.choice([0.3, 3.0, 60.0], (near, 1))
    # items passing right through the robot's point (d(tau) has a kink at 0)
    a[near:2 * near, 1] = p[near:2 * near, 1]
    return p, a


@pytest.mark.parametrize("speed", [0.0, 7.0, 300.0, "max/2", "max"])
def test_intercept_time__solves_eq9_to_1e_9_s(speed):
    scene = Scene()
    v = {"max": scene.max_belt_speed_mm_s, "max/2": scene.max_belt_speed_mm_s / 2}.get(speed, speed)
    params = make_params(scene, belt_speed_mm_s=v, dtype=np.float64)
    rng = np.random.default_rng(9)
    p, a = _random_points(rng, 1500)
    tau = np.asarray(jax.jit(jax.vmap(lambda q, b: intercept_time(q, b, params)))(p, a))
    ref = np.array([_brentq_tau(p[i], a[i], v, scene) for i in range(len(p))])
    assert np.max(np.abs(tau - ref)) < 1e-9
    # and it is a solution: tau = T(S(|A(t0 + tau) - P|))
    pick = a - np.c_[v * tau, np.zeros_like(tau)]
    again = np.asarray(move_duration(jnp.asarray(np.linalg.norm(pick - p, axis=1)), params))
    assert np.max(np.abs(again - tau)) < 1e-9


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_intercept_time__rolled_equals_unrolled_bit_for_bit(dtype):
    """``rolled=True`` (a fori_loop, what the subset DP uses to keep its program small) gives
    the unrolled steps' values exactly, at slow and fast belts."""
    scene = Scene()
    rng = np.random.default_rng(4)
    p, a = (x.astype(dtype) for x in _random_points(rng, 2000))
    for v in (7.0, 150.0, scene.max_belt_speed_mm_s / 2):
        params = make_params(scene, belt_speed_mm_s=v, dtype=dtype)
        f = [jax.jit(jax.vmap(lambda q, b, r=r, pp=params: intercept_time(q, b, pp, rolled=r))) for r in (False, True)]
        np.testing.assert_array_equal(np.asarray(f[0](p, a)), np.asarray(f[1](p, a)))


@pytest.mark.parametrize("speed", [0.0, 7.0, 12.0, 300.0, "max"])
def test_reachable__agrees_with_solving_the_intercept_near_x_min(speed):
    scene = Scene()
    v = scene.max_belt_speed_mm_s if speed == "max" else speed
    params = make_params(scene, belt_speed_mm_s=v, dtype=np.float64)
    rng = np.random.default_rng(3)
    n = 1200
    p = rng.uniform(-400.0, 400.0, (n, 2))
    y = rng.uniform(-375.0, -75.0, n)
    x = rng.uniform(-399.0, 400.0, n)
    # half of the items sit just around the last point where they can still be met
    d_star = np.hypot(scene.x_min_mm - p[:, 0], y - p[:, 1])
    t_star = np.array([_move_time64(d, scene) for d in d_star])
    rel = rng.choice([-1e-2, -1e-5, 1e-5, 1e-2, 0.5], n // 2)
    x[: n // 2] = scene.x_min_mm + np.maximum(v * t_star[: n // 2] * (1 + rel), 1e-3)
    got = np.asarray(jax.vmap(lambda q, xi, yi: reachable(q, xi, yi, params))(p, x, y))
    tau = np.array([_brentq_tau(p[i], (x[i], y[i]), v, scene) for i in range(n)])
    want = x - v * tau > scene.x_min_mm
    np.testing.assert_array_equal(got, want)
    if v > 0:
        assert 0 < want.sum() < n  # both outcomes occur


def test_reachable__sqrt_free_form_equals_the_time_comparison():
    from deltasort_jax.model.motion import reachable, reachable_direct
    from deltasort_jax.model.scene import Scene, make_params

    rng = np.random.default_rng(7)
    scene = Scene()
    for v in (0.0, 1e-3, 7.0, 100.0, 1000.0, 0.99 * scene.max_belt_speed_mm_s):
        for radius in (0.0, 20.0, 50.0, 150.0):
            p = make_params(scene, "bottom_to_top", v, dtype=np.float64, corner_radius_mm=radius)
            robot = rng.uniform(-400, 400, 2)
            x = rng.uniform(-400, -400 + max(v, 1.0) * 0.6, 5000)
            y = rng.uniform(-400, 400, 5000)
            np.testing.assert_array_equal(
                np.asarray(reachable(robot, x, y, p)), np.asarray(reachable_direct(robot, x, y, p))
            )


@pytest.mark.parametrize("speed", [0.0, 1e-3, 7.0, 100.0, "max"])
def test_meet_deadline__reachable_exactly_while_the_decision_is_before_it(speed):
    """t < meet_deadline(P, x0, y) <=> reachable(P, x0 - v t, y), away from the boundary
    itself (the two forms round differently there), and -inf / +inf at the limits."""
    from deltasort_jax.model.motion import meet_deadline, reachable

    scene = Scene()
    v = scene.max_belt_speed_mm_s if speed == "max" else speed
    params = make_params(scene, belt_speed_mm_s=v, dtype=np.float64)
    rng = np.random.default_rng(11)
    n = 4000
    robot = rng.uniform(-400.0, 400.0, (n, 2))
    x0 = rng.uniform(-399.0, 400.0 + 30.0 * v, n)
    y = rng.uniform(-375.0, -75.0, n)
    deadline = np.asarray(meet_deadline(robot.T, x0, y, params))
    if v == 0:
        assert np.all(deadline == np.inf)
        return
    # decision times around each item's deadline, never within 1e-6 s of it
    t = np.maximum(deadline + rng.choice([-1.0, 1.0], n) * rng.uniform(1e-6, 5.0, n), 0.0)
    got = np.asarray(jax.vmap(lambda q, xi, yi: reachable(q, xi, yi, params))(robot, x0 - v * t, y))
    np.testing.assert_array_equal(got, t < deadline)
    assert 0 < got.sum() < n
    past = np.asarray(meet_deadline(robot[:3].T, np.full(3, scene.x_min_mm), y[:3], params))
    assert np.all(past == -np.inf)  # at x_min an item can never be met


# ---------------------------------------------------------------------------------
# one physics: the pieces other modules take from motion, and the baselines' copy
# ---------------------------------------------------------------------------------
@pytest.mark.parametrize(("d", "r"), [(300.0, 50.0), (60.0, 50.0), (0.0, 50.0), (400.0, 0.0), (500.0, 150.0)])
def test_bow_segments__are_the_corners_of_the_bow(d, r):
    h, z0 = 150.0, -850.0
    b1, b2, b3, b4 = (float(b) for b in bow_segments(jnp.float64(d), h, r))
    r_eff = min(r, d / 2, h)
    assert b1 == pytest.approx(h - r_eff) and b4 - b3 == pytest.approx(0.5 * math.pi * r_eff)
    assert b4 + (h - r_eff) == pytest.approx(float(bow_path_length(jnp.float64(d), h, r)), rel=1e-14)
    pts = np.asarray(bow_point(jnp.asarray([b1, b2, b3, b4]), jnp.zeros(2), jnp.asarray([d, 0.0]), z0, h, r))
    # end of the climb, top of the first arc, end of the run, bottom of the second arc
    np.testing.assert_allclose(pts[:, 0], [0.0, r_eff, d - r_eff, d], atol=1e-9)
    np.testing.assert_allclose(pts[:, 2], z0 + np.array([h - r_eff, h, h, h - r_eff]), atol=1e-9)


def test_contraction_slope__same_number_from_floats_numpy_and_traced_arrays():
    scene = Scene()
    args = (scene.v_max_mm_s, scene.a_max_mm_s2, scene.h_mm)
    want = max(1.0 / args[0], 1.0 / math.sqrt(MT_K * args[1] * 2.0 * args[2]))
    assert contraction_slope(*args) == want
    assert scene.max_belt_speed_mm_s == 0.5 / want
    assert float(jax.jit(contraction_slope)(*(jnp.float64(a) for a in args))) == want
    assert float(contraction_slope(*(np.float64(a) for a in args))) == want
    # the cruise branch bounds it when a_max is large
    assert contraction_slope(5000.0, 1e7, 150.0) == 1.0 / 5000.0
    assert accel_phase_time(*args[:2]) == scene.accel_time_s


def test_entry_and_cross_times__of_items_on_a_moving_and_a_static_belt():
    scene = Scene()
    x0 = jnp.asarray([-399.0, 0.0, 400.0, 450.0])
    p = make_params(scene, belt_speed_mm_s=10.0, dtype=np.float64)
    np.testing.assert_allclose(np.asarray(entry_time(x0, p)), [0.0, 0.0, 0.0, 5.0], rtol=1e-15)
    np.testing.assert_allclose(np.asarray(cross_time(x0, p)), [0.1, 40.0, 80.0, 85.0], rtol=1e-15)
    p0 = make_params(scene, belt_speed_mm_s=0.0, dtype=np.float64)
    np.testing.assert_array_equal(np.asarray(entry_time(x0, p0)), [0.0, 0.0, 0.0, np.inf])
    np.testing.assert_array_equal(np.asarray(cross_time(x0, p0)), np.full(4, np.inf))
    # the baselines' copies give the same numbers
    for v, par in ((10.0, p), (0.0, p0)):
        np.testing.assert_array_equal(physics.entry_time(np.asarray(x0), v, scene.x_max_mm),
                                      np.asarray(entry_time(x0, par)))
        np.testing.assert_array_equal(physics.cross_time(np.asarray(x0), v, scene.x_min_mm),
                                      np.asarray(cross_time(x0, par)))


@pytest.mark.parametrize("radius", [0.0, 50.0, 100.0, 150.0])
def test_baseline_physics__equals_the_engine_physics_in_float64(radius):
    """The baselines re-implement the closed forms (they must not import the engine):
    in float64 both copies give the same numbers up to a rounding of the last bit (XLA
    and NumPy may round a division differently), the same reachability, and eq. 9's
    Newton solutions agree to 1e-12 s."""
    scene = Scene().replace(corner_radius_mm=radius)
    law = _law(scene)
    h, v_max, a_max = scene.h_mm, scene.v_max_mm_s, scene.a_max_mm_s2
    rng = np.random.default_rng(17)
    d = np.r_[0.0, 2 * radius, rng.uniform(0.0, 1100.0, 3000), rng.uniform(0.0, 2 * radius + 1.0, 500)]
    s = np.asarray(bow_path_length(jnp.asarray(d), h, radius))
    same = functools.partial(np.testing.assert_allclose, rtol=1e-15, atol=0.0)
    same(s, physics.bow_length(d, h, radius))
    np.testing.assert_array_equal(np.asarray(bow_path_length_slope(jnp.asarray(d), h, radius)),
                                  physics.bow_length_slope(d, h, radius))
    same(np.asarray(modified_trapezoid_duration(jnp.asarray(s), v_max, a_max)), physics.move_time(s, v_max, a_max))
    same(np.asarray(modified_trapezoid_duration_slope(jnp.asarray(s), v_max, a_max)),
         physics.move_time_slope(s, v_max, a_max))
    assert physics.K_MT == MT_K and physics.NEWTON_STEPS == INTERCEPT_NEWTON_STEPS
    assert physics.contraction_slope(v_max, a_max, h) == contraction_slope(v_max, a_max, h)
    v = 0.9 * scene.max_belt_speed_mm_s
    params = make_params(scene, belt_speed_mm_s=v, dtype=np.float64)
    p, a = _random_points(rng, 1000)
    engine = np.asarray(jax.vmap(lambda q, b: intercept_time(q, b, params))(p, a))
    base = physics.intercept_time(p[:, 0], p[:, 1], a[:, 0], a[:, 1], v, law)
    np.testing.assert_allclose(engine, base, rtol=0.0, atol=1e-12)
    x, y = rng.uniform(-400.0, -300.0, 1000), rng.uniform(-375.0, -75.0, 1000)
    np.testing.assert_array_equal(np.asarray(jax.vmap(lambda q, xi, yi: reachable(q, xi, yi, params))(p, x, y)),
                                  physics.reachable(p[:, 0], p[:, 1], x, y, v, scene.x_min_mm, law))
