"""Delta robot position and velocity kinematics (deltasort_jax/robot/kinematics.py)."""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from deltasort_jax.model.scene import Scene
from deltasort_jax.robot import kinematics
from deltasort_jax.robot.kinematics import check_points, make_kin, workspace_report

SCENE = Scene()
KIN = make_kin(SCENE, np.float64)
L, LS, R, RP = 325.0, 800.0, 150.0, 51.0  # Table 1
# jitted once: eager dispatch of the many small ops would dominate the test time
ik = jax.jit(kinematics.ik)
fk = jax.jit(kinematics.fk)
ik_batch = jax.jit(jax.vmap(kinematics.ik, in_axes=(0, None)))
fk_batch = jax.jit(jax.vmap(kinematics.fk, in_axes=(0, None)))
point_status = jax.jit(kinematics.point_status)
inverse_jacobian = jax.jit(kinematics.inverse_jacobian)


def _random_band_points(seed, n):
    """Points in the workspace box between the working plane and the bow top."""
    rng = np.random.default_rng(seed)
    z0 = SCENE.work_z_mm
    return np.stack([rng.uniform(-400, 400, n), rng.uniform(-400, 400, n),
                     rng.uniform(z0, z0 + SCENE.h_mm, n)], axis=-1)


def test_fk_of_ik__returns_the_point_to_1e_6_mm():
    pts = jnp.asarray(_random_band_points(0, 500))
    theta, ok = ik_batch(pts, KIN)
    assert bool(ok.all())
    p, ok_fk = fk_batch(theta, KIN)
    assert bool(ok_fk.all())
    np.testing.assert_allclose(np.asarray(p), np.asarray(pts), atol=1e-6, rtol=0)


def test_ik_of_fk__returns_the_joint_angles():
    rng = np.random.default_rng(1)
    theta = jnp.asarray(rng.uniform(-0.6, 1.5, (2000, 3)))
    p, ok_fk = fk_batch(theta, KIN)
    back, ok = ik_batch(p, KIN)
    keep = np.asarray(ok_fk & ok)
    assert keep.mean() > 0.5  # most of the box of angles is assembled
    np.testing.assert_allclose(np.asarray(back)[keep], np.asarray(theta)[keep], atol=1e-9, rtol=0)


def test_ik__hand_derived_cases():
    # theta = 0 (arms horizontal): elbow at radius R + L, plate point at radius r, so
    # the slave arm spans 424 mm horizontally: z = -sqrt(800^2 - 424^2)
    z_flat = -math.sqrt(LS**2 - (R + L - RP) ** 2)
    theta, ok = ik(jnp.array([0.0, 0.0, z_flat]), KIN)
    assert bool(ok)
    np.testing.assert_allclose(np.asarray(theta), 0.0, atol=1e-12)
    # theta = 90 deg (arms straight down): elbow at (R, -L), gap R - r = 99 mm
    z_down = -L - math.sqrt(LS**2 - (R - RP) ** 2)
    theta, ok = ik(jnp.array([0.0, 0.0, z_down]), KIN)
    assert bool(ok)
    np.testing.assert_allclose(np.asarray(theta), math.pi / 2, atol=1e-12)
    # FK of the flat pose is the centre point at z_flat
    p, ok = fk(jnp.zeros(3), KIN)
    np.testing.assert_allclose(np.asarray(p), [0.0, 0.0, z_flat], atol=1e-9)
    # a point in arm 0's plane (y = 0), solved by hand for arm 0:
    # (x + r - R - L cos t)^2 + (z + L sin t)^2 = l^2 with t = 30 deg
    t = math.radians(30.0)
    x = 120.0
    z = -L * math.sin(t) - math.sqrt(LS**2 - (x + RP - R - L * math.cos(t)) ** 2)
    theta, ok = ik(jnp.array([x, 0.0, z]), KIN)
    assert bool(ok)
    assert float(theta[0]) == pytest.approx(t, abs=1e-12)
    # arms 1 and 2 are mirror images about the xz plane: equal angles
    assert float(theta[1]) == pytest.approx(float(theta[2]), abs=1e-12)


def test_ik__centre_point_has_three_equal_angles_and_rotations_permute_the_arms():
    theta, _ = ik(jnp.array([0.0, 0.0, SCENE.work_z_mm]), KIN)
    assert np.ptp(np.asarray(theta)) < 1e-12
    p = np.array([230.0, -110.0, -700.0])
    c, s = math.cos(2 * math.pi / 3), math.sin(2 * math.pi / 3)
    rot = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
    t0, _ = ik(jnp.asarray(p), KIN)
    t1, _ = ik(jnp.asarray(rot @ p), KIN)
    # rotating the point by +120 deg hands arm i's pose to arm i + 1
    np.testing.assert_allclose(np.asarray(t1), np.roll(np.asarray(t0), 1), atol=1e-12)


def test_ik__vmap_equals_a_python_loop():
    pts = _random_band_points(2, 16)
    batched, ok = ik_batch(jnp.asarray(pts), KIN)
    for i, p in enumerate(pts):
        one, ok1 = ik(jnp.asarray(p), KIN)
        np.testing.assert_allclose(np.asarray(batched[i]), np.asarray(one), rtol=1e-13, atol=1e-13)
        assert bool(ok[i]) == bool(ok1)
    fb, _ = fk_batch(batched, KIN)
    for i in range(len(pts)):
        np.testing.assert_allclose(np.asarray(fb[i]), np.asarray(fk(batched[i], KIN)[0]), rtol=1e-13, atol=1e-10)


def test_ik__unreachable_points_are_masked_and_named():
    bad = jnp.array([[0.0, 0.0, -1200.0],    # below the reach of the stretched arms
                     [1000.0, 0.0, -750.0],   # far outside
                     [0.0, 0.0, 50.0]])       # above the base plane
    theta, ok = ik_batch(bad, KIN)
    assert not np.asarray(ok).any()
    assert np.all(np.isfinite(np.asarray(theta)))  # masked, never NaN
    good = _random_band_points(3, 4)
    with pytest.raises(ValueError, match=r"point 2 = \[1000.0, 0.0, -750.0\] mm is outside"):
        check_points(np.vstack([good[:2], np.asarray(bad[1]), good[2:]]), SCENE)
    np.testing.assert_allclose(check_points(good, SCENE),
                               np.asarray(ik_batch(jnp.asarray(good), KIN)[0]))


def test_point_status__flags_the_stretched_arms_singularity():
    # all three arms stretched: (R - r)^2 + z^2 = (L + l)^2, the lowest centre point
    z_stretch = -math.sqrt((L + LS) ** 2 - (R - RP) ** 2)
    near = point_status(jnp.array([0.0, 0.0, z_stretch + 1e-3]), KIN, 100.0)
    assert bool(near["reachable"]) and bool(near["singular"])
    assert float(near["amplification"]) > 100.0
    far = point_status(jnp.array([0.0, 0.0, SCENE.work_z_mm]), KIN, 100.0)
    assert bool(far["reachable"]) and not bool(far["singular"])
    with pytest.raises(ValueError, match="near a singular configuration"):
        check_points([[0.0, 0.0, z_stretch + 1e-3]], SCENE)


def test_inverse_jacobian__equals_the_derivative_of_ik():
    for p in _random_band_points(4, 5):
        p = jnp.asarray(p)
        theta, _ = ik(p, KIN)
        jac = jax.jit(jax.jacfwd(lambda q: kinematics.ik(q, KIN)[0]))(p)
        np.testing.assert_allclose(np.asarray(inverse_jacobian(p, theta, KIN)), np.asarray(jac),
                                   rtol=1e-9, atol=1e-12)


def test_workspace_report__default_height_reaches_the_whole_workspace():
    rep = workspace_report(SCENE, n=11)
    for name in ("work_plane", "bow_top", "band"):
        assert rep[name]["reachable_fraction"] == 1.0
        assert rep[name]["usable_fraction"] == 1.0
        assert rep[name]["unreachable_region"] is None
    fz = rep["fully_reachable_work_z"]
    assert fz["z_min_mm"] <= SCENE.work_z_mm <= fz["z_max_mm"]
    assert rep["bow_top_z_mm"] == SCENE.work_z_mm + SCENE.h_mm
    # too low a working plane loses the corners of the workspace, and says so
    low = workspace_report(SCENE.replace(work_z_mm=-1000.0), n=11)
    wp = low["work_plane"]
    assert 0.5 < wp["reachable_fraction"] < 1.0
    assert wp["unreachable_region"]["min_radius_mm"] > 400.0
    with pytest.raises(ValueError, match="grid"):
        workspace_report(SCENE, n=1)
