"""Delta robot geometry that a scene checks itself with: the inverse-kinematics equation
of one arm and the reachability of the band the bows sweep.

:mod:`deltasort_jax.robot.kinematics` (frame conventions, the full kinematics) builds
its inverse kinematics on :func:`ik_coefficients`; the scene's validation
(:func:`deltasort_jax.model.scene.load_scene`) evaluates it in NumPy on a grid, with
no compilation (about a millisecond).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

PHI_RAD = (0.0, 2.0 * math.pi / 3.0, 4.0 * math.pi / 3.0)  # directions of the three arms from +x
BAND_GRID = 41  # grid points per side of the band check (as ``deltasort workspace``)
BAND_LEVELS = 5  # heights of the band check, from work_z_mm to work_z_mm + h_mm


def ik_coefficients(x_loc, y_loc, z, active_arm_mm, slave_arm_mm, base_radius_mm, plate_radius_mm):
    """A, B, C of one arm's closure equation ``A cos theta + B sin theta = C``.

    Array-generic (NumPy or ``jax.numpy`` arrays, any matching shapes).

    Args:
        x_loc: plate centre coordinate along the arm's direction u_i, mm.
        y_loc: plate centre coordinate across u_i, mm.
        z: plate centre height (< 0 below the base), mm.
        active_arm_mm, slave_arm_mm, base_radius_mm, plate_radius_mm: the robot (Table 1), mm.
    Returns:
        (A, B, C), each of the broadcast shape, mm^2. The arm reaches the point iff
        ``|C| < sqrt(A^2 + B^2)``.
    """
    a = x_loc + plate_radius_mm - base_radius_mm
    la, ls = active_arm_mm, slave_arm_mm
    coef_a = -2.0 * la * a
    coef_b = 2.0 * la * z
    coef_c = ls**2 - la**2 - a**2 - y_loc**2 - z**2
    return coef_a, coef_b, coef_c


def band_reachable_share(scene: Any, n: int = BAND_GRID, levels: int = BAND_LEVELS) -> float:
    """Share of the band the bows sweep that the robot reaches.

    The band is the workspace rectangle ``[x_min_mm, x_max_mm] x [y_min_mm, y_max_mm]``
    at ``levels`` heights from ``work_z_mm`` to ``work_z_mm + h_mm`` (the bow top), on an
    ``n x n`` grid -- the "band" of ``deltasort workspace``.

    Args:
        scene: a :class:`deltasort_jax.model.scene.Scene`.
    Returns:
        the reachable share of the ``levels * n * n`` points, in [0, 1].
    """
    xs = np.linspace(scene.x_min_mm, scene.x_max_mm, n)
    ys = np.linspace(scene.y_min_mm, scene.y_max_mm, n)
    zs = scene.work_z_mm + np.linspace(0.0, scene.h_mm, levels)
    x, y, z = (g[..., None] for g in np.meshgrid(xs, ys, zs, indexing="ij"))  # (n, n, levels, 1)
    phi = np.asarray(PHI_RAD)
    ux, uy = np.cos(phi), np.sin(phi)  # (3,)
    coef_a, coef_b, coef_c = ik_coefficients(
        ux * x + uy * y, ux * y - uy * x, z, scene.active_arm_mm, scene.slave_arm_mm,
        scene.base_radius_mm, scene.plate_radius_mm,
    )
    rho = np.sqrt(coef_a**2 + coef_b**2)
    ok = np.all((rho > 0) & (np.abs(coef_c) < rho), axis=-1) & (z[..., 0] < 0)
    return float(ok.mean())


def check_band_reachable(scene: Any) -> None:
    """Raise ``ValueError`` unless the robot reaches the whole band its bows sweep
    (:func:`band_reachable_share` is 1), giving the reachable share."""
    if not scene.slave_arm_mm > scene.active_arm_mm:
        raise ValueError(
            f"slave_arm_mm must be > active_arm_mm = {scene.active_arm_mm}, got {scene.slave_arm_mm}"
        )
    share = band_reachable_share(scene)
    if share < 1.0:
        raise ValueError(
            f"the robot (active_arm_mm = {scene.active_arm_mm}, slave_arm_mm = {scene.slave_arm_mm}, "
            f"base_radius_mm = {scene.base_radius_mm}, plate_radius_mm = {scene.plate_radius_mm}) reaches "
            f"only {100 * share:.1f} % of the band its bows sweep (the workspace x in [{scene.x_min_mm}, "
            f"{scene.x_max_mm}], y in [{scene.y_min_mm}, {scene.y_max_mm}] mm at z from work_z_mm = "
            f"{scene.work_z_mm} to work_z_mm + h_mm, a {BAND_GRID}x{BAND_GRID} grid at {BAND_LEVELS} "
            f"heights); `deltasort workspace --scene ...` shows where"
        )
