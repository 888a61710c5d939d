"""Figures of the robot's kinematics: one slot's joint trajectory, and the workspace's
reachability and conditioning.

Drawing only (matplotlib's object API, no pyplot state; PNG by its Agg renderer): the
samples come from :func:`deltasort_jax.robot.trajectory.sample_moves`, the workspace grid
from :func:`deltasort_jax.robot.kinematics.plane_status`. ``deltasort trajectory
--figure`` and ``deltasort workspace --figure`` call them.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
from matplotlib.figure import Figure
from matplotlib.patches import Rectangle

from ..files import atomic_savefig
from ..model.scene import Scene
from ..robot.kinematics import plane_status
from ..robot.trajectory import check_limits


def slot_figure(df: pd.DataFrame, scene: Scene, beat: int, slot: int, path: str | Path) -> None:
    """Figure (PNG) of the pick and place moves of one slot: the Cartesian path (top view
    and height along the path) and the joint angles, speeds and accelerations against
    time, with the scene's joint limits.

    Args:
        df: a trajectory (:func:`deltasort_jax.robot.trajectory.sample_moves`; the columns
            of ``docs/formats.md#joint-trajectories``).
        scene: the trajectory's scene (workspace, item band, joint limits).
        beat, slot: the slot whose two moves are drawn.
        path: the PNG to write.
    Raises:
        ValueError: the trajectory has no samples of that beat and slot.
    """
    sel = df[(df["beat"] == beat) & (df["slot"] == slot)]
    if sel.empty:
        have = sorted(set(zip(df["beat"], df["slot"], strict=True)))
        raise ValueError(f"no samples for beat {beat}, slot {slot}; the trajectory has "
                         f"{len(have)} (beat, slot) pairs, e.g. {have[:3]}")
    vlim, alim = check_limits(scene)
    fig = Figure(figsize=(15, 8.5))
    axes = fig.subplots(2, 3)
    ax = axes[0, 0]
    ax.add_patch(Rectangle((scene.x_min_mm, scene.y_min_mm), scene.x_max_mm - scene.x_min_mm,
                           scene.y_max_mm - scene.y_min_mm, fill=False, ls=":", color="grey"))
    ax.axhspan(scene.belt_y_min_mm, scene.belt_y_max_mm, color="tan", alpha=0.3, label="item band")
    for kind, color in (("pick", "tab:blue"), ("place", "tab:red")):
        m = sel[sel["move"] == kind]
        ax.plot(m["x_mm"], m["y_mm"], color=color, label=kind)
        if len(m):
            ax.plot(m["x_mm"].iloc[-1], m["y_mm"].iloc[-1], "o", color=color)
    ax.set(xlabel="x (mm)", ylabel="y (mm)", title=f"beat {beat}, slot {slot}: top view", aspect="equal")
    ax.legend(fontsize=8)
    ax = axes[0, 1]
    for kind, color in (("pick", "tab:blue"), ("place", "tab:red")):
        m = sel[sel["move"] == kind]
        if len(m):
            horiz = np.hypot(m["x_mm"] - m["x_mm"].iloc[0], m["y_mm"] - m["y_mm"].iloc[0])
            ax.plot(horiz, m["z_mm"], color=color, label=kind)
    ax.set(xlabel="horizontal distance from the move's start (mm)", ylabel="z (mm)", title="bow path")
    ax.legend(fontsize=8)
    panels = [(axes[0, 2], "theta", "rad", "joint angle (rad)", None),
              (axes[1, 0], "omega", "rad_s", "joint speed (rad/s)", vlim),
              (axes[1, 1], "alpha", "rad_s2", "joint acceleration (rad/s$^2$)", alim)]
    colors = ("tab:green", "tab:purple", "tab:orange")
    for ax, name, unit, label, lim in panels:
        for kind, ls in (("pick", "-"), ("place", "--")):
            m = sel[sel["move"] == kind]
            for j in range(3):
                ax.plot(m["t_s"], m[f"{name}{j + 1}_{unit}"], ls=ls, color=colors[j],
                        label=f"joint {j + 1}" if kind == "pick" else None)
        if lim is not None:
            for sgn in (1, -1):
                ax.axhline(sgn * lim, color="k", lw=0.8, ls=":")
        ax.set(xlabel="t (s)", ylabel=label)
        ax.legend(fontsize=8)
    ax = axes[1, 2]
    for kind, ls in (("pick", "-"), ("place", "--")):
        m = sel[sel["move"] == kind]
        speed = np.abs(m[[f"omega{j}_rad_s" for j in (1, 2, 3)]].to_numpy()).max(axis=1) / vlim
        accel = np.abs(m[[f"alpha{j}_rad_s2" for j in (1, 2, 3)]].to_numpy()).max(axis=1) / alim
        ax.plot(m["t_s"], speed, ls=ls, color="tab:blue", label="max |omega| / limit" if kind == "pick" else None)
        ax.plot(m["t_s"], accel, ls=ls, color="tab:red", label="max |alpha| / limit" if kind == "pick" else None)
    ax.axhline(1.0, color="k", lw=0.8, ls=":")
    ax.set(xlabel="t (s)", ylabel="fraction of the joint limit", title="solid: pick, dashed: place")
    ax.legend(fontsize=8)
    fig.tight_layout()
    atomic_savefig(fig, path, dpi=110)


def workspace_figure(scene: Scene, grid: int, cond_singular: float, path: str | Path) -> None:
    """Figure (PNG) of the Jacobian condition number over the workspace at the working
    height and at the bow top, unreachable or near-singular points in red.

    Args:
        scene: the scene (workspace, item band, ``work_z_mm``, ``h_mm``).
        grid: grid points per side.
        cond_singular: condition number above which a point counts as near-singular.
        path: the PNG to write.
    """
    fig = Figure(figsize=(11, 4.8))
    axes = fig.subplots(1, 2)
    for ax, (label, z) in zip(axes, (("working plane", scene.work_z_mm),
                                     ("bow top", scene.work_z_mm + scene.h_mm)), strict=True):
        st = plane_status(scene, z, grid, cond_singular)
        ok = st["reachable"] & ~st["singular"]
        cond = np.where(ok, st["cond"], np.nan).reshape(grid, grid)
        im = ax.imshow(cond.T, origin="lower", cmap="viridis",
                       extent=(scene.x_min_mm, scene.x_max_mm, scene.y_min_mm, scene.y_max_mm))
        bad = (~ok).reshape(grid, grid)
        if bad.any():
            ax.contourf(st["x"].reshape(grid, grid), st["y"].reshape(grid, grid), bad.astype(float),
                        levels=[0.5, 1.5], colors="red", alpha=0.5)
        ax.axhspan(scene.belt_y_min_mm, scene.belt_y_max_mm, fill=False, ls="--", color="w")
        ax.set(title=f"{label}, z = {z:g} mm ({100 * ok.mean():.1f} % usable)", xlabel="x (mm)",
               ylabel="y (mm)")
        fig.colorbar(im, ax=ax, label="Jacobian condition number")
    fig.tight_layout()
    atomic_savefig(fig, path, dpi=110)
