"""Position and velocity kinematics of the 3-RUS Delta robot (Table 1 dimensions).

Conventions (``docs/formats.md#frame-conventions``): the base frame sits at the centre of the base
plate, z up, the working plane below it (z < 0). Arm ``i`` (i = 0, 1, 2) has its motor
axis at radius ``base_radius_mm`` in the direction ``phi_i = 0, 120, 240`` degrees from
+x; the axis is horizontal and perpendicular to that direction, so the active arm
swings in the vertical plane through the z axis and ``u_i = (cos phi_i, sin phi_i, 0)``.
``theta_i`` is the active arm's angle below the base plane (0 horizontal, positive
downwards). ``(x, y, z)`` is the centre of the travelling plate; the slave arm (a
parallelogram of length ``slave_arm_mm``) joins the elbow to the plate point at radius
``plate_radius_mm`` in direction ``phi_i``.

With ``E_i(theta) = (R + L cos theta) u_i - L sin theta e_z`` (elbow) and the plate
point ``C_i = p + r u_i`` the three closure equations are

    f_i(p, theta_i) = |C_i - E_i(theta_i)|^2 - l^2 = 0.

Inverse kinematics solves each one for ``theta_i`` (``A cos + B sin = C``, the elbow-out
branch); forward kinematics intersects the three spheres of radius ``l`` around
``E_i - r u_i`` and keeps the lower point. Differentiating ``f`` gives the velocity
relation ``J_p p_dot + J_theta theta_dot = 0`` with ``J_p`` rows ``s_i = C_i - E_i``
(the slave-arm vectors) and ``J_theta = diag(-s_i . E_i')``; the inverse Jacobian is
``theta_dot = diag(1 / (s_i . E_i')) J_p p_dot`` (rad per mm).

Two kinds of singularity, both reported, never hidden as NaN:

* serial (workspace boundary): ``s_i . E_i' = 0`` -- active and slave arm aligned, the
  IK discriminant is zero; past it there is no solution (``reachable`` False);
* parallel: ``det J_p = 0`` -- the three slave arms parallel to one plane.

``condition_number`` (2-norm, of ``J_p^-1 J_theta``, dimensionless since every joint is
in rad and every Cartesian axis in mm) measures the distance from both.

Every function on one point is pure ``jax.numpy`` and ``vmap``-able; the NumPy-facing
helpers (:func:`check_points`, :func:`workspace_report`) validate eagerly and raise
``ValueError`` naming the bad point.
"""

from __future__ import annotations

import math
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from ..model.delta import PHI_RAD, ik_coefficients
from ..model.scene import Scene

# A reachable configuration is reported as near-singular when its Jacobian condition
# number or its speed amplification (see :func:`point_status`) exceeds this: some
# Cartesian direction then needs joint speeds 100 times those of the best direction,
# or 100 times those of an elbow moving with the plate.
COND_SINGULAR = 100.0


class Kin(NamedTuple):
    """Delta robot dimensions (Table 1), traced scalars of shape (), mm."""

    active_arm_mm: Any
    slave_arm_mm: Any
    base_radius_mm: Any
    plate_radius_mm: Any


def make_kin(scene: Scene, dtype: Any = np.float64) -> Kin:
    """The robot dimensions of ``scene`` as :class:`Kin` (validated here)."""
    vals = dict(
        active_arm_mm=scene.active_arm_mm,
        slave_arm_mm=scene.slave_arm_mm,
        base_radius_mm=scene.base_radius_mm,
        plate_radius_mm=scene.plate_radius_mm,
    )
    for name, v in vals.items():
        if not (math.isfinite(v) and v > 0):
            raise ValueError(f"{name} must be a finite number > 0, got {v}")
    if scene.slave_arm_mm <= scene.active_arm_mm:
        raise ValueError(
            f"slave_arm_mm must be > active_arm_mm = {scene.active_arm_mm}, got {scene.slave_arm_mm}"
        )
    return Kin(**{k: np.asarray(v, dtype=dtype) for k, v in vals.items()})


def _dirs(dtype):
    """(3, 2) unit vectors u_i in the base plane."""
    phi = jnp.asarray(PHI_RAD, dtype=dtype)
    return jnp.stack([jnp.cos(phi), jnp.sin(phi)], axis=-1)


def elbows(theta, kin: Kin):
    """Elbow points E_i(theta_i).

    Args:
        theta: (3,) active-arm angles, rad.
    Returns:
        (3, 3) elbow positions, mm, one row per arm.
    """
    u = _dirs(theta.dtype)
    rad = kin.base_radius_mm + kin.active_arm_mm * jnp.cos(theta)
    return jnp.concatenate([rad[:, None] * u, (-kin.active_arm_mm * jnp.sin(theta))[:, None]], axis=-1)


def _ik_coeffs(p, kin: Kin):
    """A, B, C of ``A cos theta_i + B sin theta_i = C`` per arm (each (3,))."""
    u = _dirs(p.dtype)
    x_loc = u @ p[:2]  # coordinate along u_i
    y_loc = u[:, 0] * p[1] - u[:, 1] * p[0]  # across u_i
    return ik_coefficients(x_loc, y_loc, p[2], kin.active_arm_mm, kin.slave_arm_mm, kin.base_radius_mm,
                           kin.plate_radius_mm)


def ik_margin(p, kin: Kin):
    """Reachability margin of each arm, ``1 - |C| / sqrt(A^2 + B^2)``.

    Positive inside the workspace, 0 on its boundary (serial singularity), negative
    outside. Args: p (3,) mm. Returns (3,).
    """
    coef_a, coef_b, coef_c = _ik_coeffs(p, kin)
    rho = jnp.sqrt(coef_a**2 + coef_b**2)
    return jnp.where(rho > 0, 1.0 - jnp.abs(coef_c) / jnp.where(rho > 0, rho, 1.0), -1.0)


def ik(p, kin: Kin):
    """Inverse position kinematics, elbow-out branch.

    Args:
        p: (3,) travelling-plate centre (x, y, z), mm, z < 0.
        kin: :class:`Kin`.
    Returns:
        theta (3,) rad (where unreachable, the value at the clipped discriminant, finite),
        reachable () bool: every arm has a solution and p lies below the base (z < 0).
    """
    coef_a, coef_b, coef_c = _ik_coeffs(p, kin)
    rho = jnp.sqrt(coef_a**2 + coef_b**2)
    ratio = coef_c / jnp.where(rho > 0, rho, 1.0)
    ok = (jnp.abs(ratio) < 1.0) & (rho > 0)
    # theta = atan2(B, A) + acos(C / rho): the branch with the elbow outside the
    # plate point (d f / d theta < 0), i.e. the usual Delta assembly mode.
    theta = jnp.arctan2(coef_b, coef_a) + jnp.arccos(jnp.clip(ratio, -1.0, 1.0))
    return theta, jnp.all(ok) & (p[2] < 0)


def fk(theta, kin: Kin):
    """Forward position kinematics: the lower intersection of the three spheres.

    Args:
        theta: (3,) active-arm angles, rad.
    Returns:
        p (3,) plate centre, mm (finite even where there is no solution),
        ok () bool: the spheres intersect and their centres are not collinear.
    """
    u = _dirs(theta.dtype)
    e = elbows(theta, kin)
    # sphere centres: the elbows moved inwards by the plate radius
    c = e - kin.plate_radius_mm * jnp.concatenate([u, jnp.zeros((3, 1), theta.dtype)], axis=-1)
    d12 = c[1] - c[0]
    d = jnp.sqrt(jnp.sum(d12**2))
    ex = d12 / jnp.where(d > 0, d, 1.0)
    d13 = c[2] - c[0]
    i = ex @ d13
    ey_raw = d13 - i * ex
    j = jnp.sqrt(jnp.sum(ey_raw**2))
    ey = ey_raw / jnp.where(j > 0, j, 1.0)
    ez = jnp.cross(ex, ey)
    # equal radii: x = d / 2; y from the third sphere (trilateration)
    x = 0.5 * d
    y = (i**2 + j**2 - 2.0 * i * x) / (2.0 * jnp.where(j > 0, j, 1.0))
    zz = kin.slave_arm_mm**2 - x**2 - y**2
    h = jnp.sqrt(jnp.maximum(zz, 0.0))
    base = c[0] + x * ex + y * ey
    # the lower of the two solutions
    sign = jnp.where(ez[2] > 0, -1.0, 1.0)
    p = base + sign * h * ez
    ok = (zz >= 0) & (d > 0) & (j > 1e-9 * kin.slave_arm_mm)
    return p, ok


def inverse_jacobian(p, theta, kin: Kin):
    """theta_dot = Jinv @ p_dot (rad/mm), from the closure equations.

    Args:
        p: (3,) plate centre, mm; theta: (3,) its IK angles, rad.
    Returns:
        (3, 3) Jinv, rad per mm (infinite rows at a serial singularity).
    """
    u = _dirs(p.dtype)
    u3 = jnp.concatenate([u, jnp.zeros((3, 1), p.dtype)], axis=-1)
    s = p[None, :] + kin.plate_radius_mm * u3 - elbows(theta, kin)  # slave-arm vectors (3, 3)
    de = kin.active_arm_mm * jnp.concatenate(
        [-jnp.sin(theta)[:, None] * u, -jnp.cos(theta)[:, None]], axis=-1
    )  # dE_i / d theta_i
    return s / jnp.sum(s * de, axis=-1)[:, None]


def condition_number(p, theta, kin: Kin):
    """2-norm condition number of the Jacobian at (p, theta) (inf if singular)."""
    sv = singular_values(inverse_jacobian(p, theta, kin))
    return jnp.where(sv[-1] > 0, sv[0] / jnp.where(sv[-1] > 0, sv[-1], 1.0), jnp.inf)


def singular_values(m):
    """Singular values (3,) of a 3x3 matrix, descending; all inf if it is not finite
    (LAPACK is never handed inf or NaN)."""
    finite = jnp.all(jnp.isfinite(m))
    sv = jnp.linalg.svd(jnp.where(finite, m, jnp.eye(3, dtype=m.dtype)), compute_uv=False)
    return jnp.where(finite, sv, jnp.inf)


def transmission_indices(p, theta, kin: Kin):
    """Dimensionless distances from the two singularities, each in [0, 1].

    Returns:
        serial (3,): ``|s_i . E_i'| / (l L)``, the sine of the angle between active
        and slave arm (0: arm stretched or folded, the workspace boundary);
        parallel (): ``|det [s_1; s_2; s_3]| / l^3`` (0: slave arms parallel to a plane).
    """
    u = _dirs(p.dtype)
    u3 = jnp.concatenate([u, jnp.zeros((3, 1), p.dtype)], axis=-1)
    s = p[None, :] + kin.plate_radius_mm * u3 - elbows(theta, kin)
    de = kin.active_arm_mm * jnp.concatenate(
        [-jnp.sin(theta)[:, None] * u, -jnp.cos(theta)[:, None]], axis=-1
    )
    serial = jnp.abs(jnp.sum(s * de, axis=-1)) / (kin.slave_arm_mm * kin.active_arm_mm)
    parallel = jnp.abs(jnp.linalg.det(s)) / kin.slave_arm_mm**3
    return serial, parallel


def point_status(p, kin: Kin, cond_singular: float = COND_SINGULAR):
    """IK and its quality at one point.

    Returns:
        dict of theta (3,) rad; reachable () bool; cond () the Jacobian's condition
        number (large near a parallel singularity); amplification () ``L ||J^-1||_2``,
        the largest joint speed times the active arm length per unit plate speed
        (1: the elbow moves as fast as the plate; large near a serial singularity, also
        where all three arms are stretched at once and the condition number stays
        small); singular () reachable but ``cond`` or ``amplification`` above
        ``cond_singular``; margin (3,) (see :func:`ik_margin`).
    """
    theta, reach = ik(p, kin)
    sv = singular_values(inverse_jacobian(p, theta, kin))
    cond = jnp.where(reach & (sv[-1] > 0), sv[0] / jnp.where(sv[-1] > 0, sv[-1], 1.0), jnp.inf)
    amp = jnp.where(reach, kin.active_arm_mm * sv[0], jnp.inf)
    return dict(
        theta=theta,
        reachable=reach,
        singular=reach & ~((cond <= cond_singular) & (amp <= cond_singular)),
        cond=cond,
        amplification=amp,
        margin=ik_margin(p, kin),
    )


_status_batch = jax.jit(jax.vmap(point_status, in_axes=(0, None, None)))


def check_points(points, scene: Scene, cond_singular: float = COND_SINGULAR, what: str = "point"):
    """IK of many points, raising ``ValueError`` naming the first bad one.

    Args:
        points: (M, 3) mm.
    Returns:
        theta (M, 3) rad (NumPy float64).
    Raises:
        ValueError: a point is unreachable or near-singular.
    """
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    if not np.all(np.isfinite(pts)):
        i = int(np.argmax(~np.all(np.isfinite(pts), axis=1)))
        raise ValueError(f"{what} {i} = {pts[i].tolist()} is not finite")
    st = jax.device_get(_status_batch(jnp.asarray(pts), make_kin(scene), float(cond_singular)))
    bad = ~st["reachable"]
    if bad.any():
        i = int(np.argmax(bad))
        raise ValueError(
            f"{what} {i} = {np.round(pts[i], 3).tolist()} mm is outside the Delta robot's workspace "
            f"(arm margins {np.round(st['margin'][i], 4).tolist()}; negative = unreachable arm)"
        )
    if st["singular"].any():
        i = int(np.argmax(st["singular"]))
        raise ValueError(
            f"{what} {i} = {np.round(pts[i], 3).tolist()} mm is near a singular configuration "
            f"(Jacobian condition number {st['cond'][i]:.3g}, speed amplification "
            f"{st['amplification'][i]:.3g}; limit {cond_singular})"
        )
    return np.asarray(st["theta"])


# ---------------------------------------------------------------------------------
# workspace analysis
# ---------------------------------------------------------------------------------
def _grid(scene: Scene, n: int):
    xs = np.linspace(scene.x_min_mm, scene.x_max_mm, n)
    ys = np.linspace(scene.y_min_mm, scene.y_max_mm, n)
    gx, gy = np.meshgrid(xs, ys, indexing="ij")
    return gx.ravel(), gy.ravel()


def plane_status(scene: Scene, z_mm: float, n: int = 41, cond_singular: float = COND_SINGULAR):
    """Status of an ``n x n`` grid over the workspace rectangle at height ``z_mm``.

    Returns:
        dict of NumPy arrays (n*n,): x, y and the fields of :func:`point_status`.
    """
    if not (isinstance(n, int) and 2 <= n <= 1001):
        raise ValueError(f"grid must be an integer in [2, 1001], got {n}")
    gx, gy = _grid(scene, n)
    pts = np.stack([gx, gy, np.full_like(gx, z_mm)], axis=-1)
    st = jax.device_get(_status_batch(jnp.asarray(pts), make_kin(scene), float(cond_singular)))
    st = {k: np.asarray(v) for k, v in st.items()}
    st["x"], st["y"] = gx, gy
    return st


def _plane_summary(st, n: int) -> dict[str, Any]:
    ok = st["reachable"] & ~st["singular"]
    out: dict[str, Any] = {
        "reachable_fraction": float(st["reachable"].mean()),
        "usable_fraction": float(ok.mean()),
        "singular_points": int(st["singular"].sum()),
    }
    if ok.any():
        th = st["theta"][ok]
        out["theta_min_rad"] = float(th.min())
        out["theta_max_rad"] = float(th.max())
        out["cond_min"] = float(st["cond"][ok].min())
        out["cond_max"] = float(st["cond"][ok].max())
        out["amplification_min"] = float(st["amplification"][ok].min())
        out["amplification_max"] = float(st["amplification"][ok].max())
        out["min_arm_margin"] = float(st["margin"][ok].min())
    bad = ~ok
    if bad.any():
        bx, by = st["x"][bad], st["y"][bad]
        out["unreachable_region"] = {
            "points": int(bad.sum()),
            "x_range_mm": [float(bx.min()), float(bx.max())],
            "y_range_mm": [float(by.min()), float(by.max())],
            "min_radius_mm": float(np.hypot(bx, by).min()),
            "examples_mm": [[float(a), float(b)] for a, b in list(zip(bx, by, strict=True))[:5]],
        }
    else:
        out["unreachable_region"] = None
    return out


def _band_status(z, gx, gy, levels, kin, cond_singular):
    """Whether every grid point of the planes ``z + levels`` is usable, and the largest
    inverse-Jacobian norm (rad/mm) among them."""

    def one(x, y, dz):
        p = jnp.stack([x, y, z + dz])
        st = point_status(p, kin, cond_singular)
        jn = singular_values(inverse_jacobian(p, st["theta"], kin))[0]
        good = st["reachable"] & ~st["singular"]
        return good, jnp.where(good, jn, jnp.inf)

    good, jn = jax.vmap(lambda dz: jax.vmap(lambda x, y: one(x, y, dz))(gx, gy))(levels)
    return jnp.all(good), jnp.max(jn)


_band_scan = jax.jit(jax.vmap(_band_status, in_axes=(0, None, None, None, None, None)))


def z_range_fully_reachable(scene: Scene, n: int = 41, z_lo: float = -1200.0, z_hi: float = -300.0,
                            step: float = 5.0, cond_singular: float = COND_SINGULAR):
    """Working heights z whose whole bow band [z, z + h] reaches every grid point.

    Scans z in ``[z_lo, z_hi]`` every ``step`` mm, and checks the planes z and z + h
    (the band between them is checked at five heights).

    Returns:
        dict with ``z_min_mm``, ``z_max_mm`` of the fully reachable working heights (None
        if none) and ``best_z_mm``: the height of least worst-case inverse-Jacobian norm
        (largest joint speed per unit Cartesian speed, rad/mm) over the band.
    """
    zs = np.arange(z_lo, z_hi + 0.5 * step, step)
    gx, gy = _grid(scene, n)
    levels = np.linspace(0.0, scene.h_mm, 5)
    kin = make_kin(scene)
    full, norm = jax.device_get(_band_scan(jnp.asarray(zs), jnp.asarray(gx), jnp.asarray(gy),
                                           jnp.asarray(levels), kin, float(cond_singular)))
    full, norm = np.asarray(full), np.asarray(norm)
    if not full.any():
        return {"z_min_mm": None, "z_max_mm": None, "best_z_mm": None}
    best = int(np.argmin(np.where(full, norm, np.inf)))
    return {
        "z_min_mm": float(zs[full].min()),
        "z_max_mm": float(zs[full].max()),
        "best_z_mm": float(zs[best]),
        "best_max_jinv_norm_rad_per_mm": float(norm[best]),
    }


def workspace_report(scene: Scene, n: int = 41, cond_singular: float = COND_SINGULAR) -> dict[str, Any]:
    """Reachability of the workspace rectangle at the working height and the bow top.

    Returns:
        JSON-ready dict: robot dimensions, ``work_z_mm``, ``bow_top_z_mm``, per plane
        (``work_plane``, ``bow_top``, ``band``: five heights from one to the other) the
        reachable fraction of an ``n x n`` grid, the usable fraction (reachable and not
        near-singular), joint angle and condition number ranges, and the unreachable
        region; plus the z range over which the whole band is reachable.
    """
    z0 = scene.work_z_mm
    top = z0 + scene.h_mm
    planes = {"work_plane": plane_status(scene, z0, n, cond_singular),
              "bow_top": plane_status(scene, top, n, cond_singular)}
    band = [plane_status(scene, z0 + dz, n, cond_singular) for dz in np.linspace(0, scene.h_mm, 5)]
    band_st = {k: np.concatenate([b[k] for b in band]) for k in band[0]}
    out: dict[str, Any] = {
        "active_arm_mm": scene.active_arm_mm,
        "slave_arm_mm": scene.slave_arm_mm,
        "base_radius_mm": scene.base_radius_mm,
        "plate_radius_mm": scene.plate_radius_mm,
        "work_z_mm": z0,
        "bow_top_z_mm": top,
        "workspace_x_mm": [scene.x_min_mm, scene.x_max_mm],
        "workspace_y_mm": [scene.y_min_mm, scene.y_max_mm],
        "grid": n,
        "cond_singular": cond_singular,
    }
    for name, st in planes.items():
        out[name] = _plane_summary(st, n)
    out["band"] = _plane_summary(band_st, n)
    out["fully_reachable_work_z"] = z_range_fully_reachable(scene, min(n, 21), cond_singular=cond_singular)
    return out
