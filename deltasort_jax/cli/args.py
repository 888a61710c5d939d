"""Options shared by several commands: item streams (``--stream ...``) and ``--vision``."""

from __future__ import annotations

import argparse

from ..engine.streams import STREAM_KINDS, StreamSpec

DEFAULT_SPEC = StreamSpec()


def add_stream_args(p: argparse.ArgumentParser) -> None:
    """--stream and its parameters (``docs/model.md#item-streams``)."""
    g = p.add_argument_group("item stream")
    g.add_argument("--stream", default="paper", help=f"what comes down the belt: {', '.join(STREAM_KINDS)} "
                   "(default paper: the paper's beats)")
    g.add_argument("--density", type=float, default=None,
                   help="uniform/clustered: items per metre of belt (default: the scene's item_density_per_m)")
    g.add_argument("--rate", type=float, default=None, help="poisson: arrivals per second")
    g.add_argument("--cluster-size", type=int, default=DEFAULT_SPEC.cluster_size,
                   help=f"clustered: items per bunch (default {DEFAULT_SPEC.cluster_size})")
    g.add_argument("--cluster-spread-mm", type=float, default=DEFAULT_SPEC.cluster_spread_mm,
                   help=f"clustered: sd of a bunch around its centre, mm (default {DEFAULT_SPEC.cluster_spread_mm:g})")
    g.add_argument("--non-overlapping", action="store_true",
                   help="draw items at least item_diameter_mm apart (centre distance)")


def add_lookahead_args(p: argparse.ArgumentParser, unit: str = "beat") -> None:
    """The look-ahead planners' options (``dp``, ``rollout``, ``beam``; their config fields,
    ``cli.core.PLANNER_OPTIONS``); ``unit`` names what a rollout runs to the end of."""
    p.add_argument("--window", type=int, default=None, help="dp: items per DP window (default 9, at most 20)")
    p.add_argument("--tail", type=int, default=None,
                   help="dp: DP layers (the most items, then one and two fewer, ...) whose best set is completed "
                        "by the base policy to choose the first pick (default 3; 0: the window's DP alone)")
    p.add_argument("--tail-horizon", type=int, default=None,
                   help="dp: base-policy picks simulated after the window in each completion (default 9)")
    p.add_argument("--shifts", type=int, default=None,
                   help="dp: windows per decision, of the ranks 0..W-1, 1..W, ... (default 1: the first W ranks)")
    p.add_argument("--base", default=None, help="rollout, beam, dp: the base policy (default fs)")
    p.add_argument("--width", type=int, default=None, help="rollout, beam: candidates scored per pick (default 4)")
    p.add_argument("--horizon", type=int, default=None,
                   help=f"rollout: base picks simulated after a candidate (default: to the end of the {unit}); "
                        "beam: levels searched (default 3)")
    p.add_argument("--beam", type=int, default=None, help="beam: partial orders kept per level (default 4)")


def add_vision_arg(p: argparse.ArgumentParser) -> None:
    p.add_argument("--vision", action="store_true",
                   help="plan and pick from the camera's tracks (scene camera_*, detect_*, filter_tol_mm, "
                        "grip_tol_mm), not the true positions")


def stream_spec(args) -> StreamSpec:
    """The :class:`StreamSpec` of parsed ``--stream ...`` options (not yet checked)."""
    kind = args.stream
    return StreamSpec(
        kind=kind,
        density_per_m=args.density,
        rate_per_s=args.rate,
        cluster_size=args.cluster_size if kind == "clustered" else DEFAULT_SPEC.cluster_size,
        cluster_spread_mm=args.cluster_spread_mm if kind == "clustered" else DEFAULT_SPEC.cluster_spread_mm,
        non_overlapping=bool(args.non_overlapping),
    )
