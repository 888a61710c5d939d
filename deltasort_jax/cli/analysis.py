"""Analysis subcommands: ``tune-lambda``, ``bound``, ``calibrate``, ``figures``.

Each writes its files into ``--out`` (default ``results/``), prints its Markdown
report section (or the JSON summary with ``--json``), and shows a tqdm progress bar
on stderr (``--no-progress`` turns it off).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path


def _common(p: argparse.ArgumentParser) -> None:
    p.add_argument("--scene", default=None, help="TOML scene file or preset name (default: paper)")
    p.add_argument("--seed", type=int, default=0, help="seed of every random draw (default 0)")
    p.add_argument("--out", default="results", help="output folder (default results/)")
    p.add_argument("--quick", action="store_true", help="small samples (seconds, for smoke tests)")
    p.add_argument("--json", action="store_true", help="print the JSON summary instead of the report")
    p.add_argument("--no-progress", action="store_true", help="no progress bar on stderr")


def _positive(name: str, value, lo: int = 1):
    if value is not None and value < lo:
        raise ValueError(f"{name} must be >= {lo}, got {value}")
    return value


def _floats(text: str | None, name: str):
    if text is None:
        return None
    try:
        vals = [float(v) for v in text.split(",") if v.strip()]
    except ValueError as exc:
        raise ValueError(f"{name} must be a comma-separated list of numbers, got {text!r}") from exc
    if not vals:
        raise ValueError(f"{name} must list at least one number")
    return vals


def _speeds(text: str | None):
    """``a:b:step`` (inclusive range) or a comma list of belt speeds, mm/s."""
    if text is None:
        return None
    if ":" in text:
        import numpy as np

        try:
            a, b, step = (float(v) for v in text.split(":"))
        except ValueError as exc:
            raise ValueError(f"speeds must be 'start:stop:step' or a comma list, got {text!r}") from exc
        if step <= 0 or b < a:
            raise ValueError(f"speeds range needs stop >= start and step > 0, got {text!r}")
        return list(np.round(np.arange(a, b + step / 2, step), 6))
    return _floats(text, "speeds")


def _finish(args, module, summary) -> int:
    if args.json:
        print(json.dumps(summary, indent=2, default=str))
    else:
        print(module.report_md(args.out))
    return 0


def cmd_tune_lambda(args) -> int:
    from ..studies import lambda_search
    lams = _floats(args.lambdas, "lambdas")
    if lams is not None and any(v < 0 for v in lams):
        raise ValueError(f"lambdas must be >= 0, got {lams}")
    summary = lambda_search.run(
        args.out, quick=args.quick, seed=args.seed, progress=not args.no_progress, scene=args.scene,
        beats=_positive("beats", args.beats, 2), seeds=_positive("seeds", args.seeds),
        speeds=_speeds(args.speeds), lambdas=lams, steps=_positive("steps", args.steps))
    return _finish(args, lambda_search, summary)


def cmd_bound(args) -> int:
    from ..studies import bounds
    summary = bounds.run(args.out, quick=args.quick, seed=args.seed, progress=not args.no_progress,
                         scene=args.scene, beats=_positive("beats", args.beats),
                         ga_beats=_positive("ga-beats", args.ga_beats, 0))
    return _finish(args, bounds, summary)


def cmd_calibrate(args) -> int:
    from ..studies import calibration
    if args.write_preset is not None and not args.write_preset.replace("_", "").isalnum():
        raise ValueError(f"write-preset must be a name of letters, digits and _, got {args.write_preset!r}")
    summary = calibration.run(
        args.out, quick=args.quick, seed=args.seed, progress=not args.no_progress, scene=args.scene,
        n_random=_positive("candidates", args.candidates), generations=_positive("generations", args.generations, 0),
        beats=_positive("beats", args.beats, 2), top_k=_positive("top-k", args.top_k))
    if args.write_preset:
        dst = (Path(__file__).resolve().parents[1] / "presets") / f"{args.write_preset}.toml"
        text = (Path(args.out) / "paper_fit.toml").read_text().replace(
            'name = "paper_fit"', f'name = "{args.write_preset}"')
        dst.write_text(text)
        summary["preset_written"] = str(dst)
    return _finish(args, calibration, summary)


def cmd_figures(args) -> int:
    from ..report import figures as render
    from ..studies import figures
    summary = figures.run(args.out, quick=args.quick, seed=args.seed, progress=not args.no_progress,
                          scene=args.scene, beats=_positive("beats", args.beats, 2),
                          ga_beats=_positive("ga-beats", args.ga_beats))
    written = render.plot_all(args.out)
    if not args.json:
        print("\n".join(str(Path(args.out) / "figures" / f) for f in written))
    return _finish(args, render, summary)


def register(sub) -> None:
    p = sub.add_parser("tune-lambda", help="lambda x belt-speed grid (exact) and an optax tuner (surrogate)",
                       description="Continuous greedy runs over lambda x belt speed x order x stream (one "
                                   "compiled program), then Adam on log lambda with the softmin surrogate, "
                                   "scored again exactly. Writes lambda_grid.csv, lambda_runs.csv, "
                                   "lambda_tuning.csv, lambda_summary.json.")
    _common(p)
    p.add_argument("--beats", type=int, default=None, help="beats per continuous run (default 50; quick 12)")
    p.add_argument("--seeds", type=int, default=None, help="random streams (default 3; quick 2)")
    p.add_argument("--speeds", default=None, help="belt speeds 'start:stop:step' or a comma list "
                                                  "(default 6.8:8.4:0.05; quick 7.0:8.5:0.3)")
    p.add_argument("--lambdas", default=None, help="comma list (default 0,1,3,10,30,100,300,1000,3000)")
    p.add_argument("--steps", type=int, default=None, help="Adam steps (default 30; quick 4)")
    p.set_defaults(func=cmd_tune_lambda)

    p = sub.add_parser("bound", help="exact static optimum, moving-belt achievable schedule and lower bound",
                       description="On the same random single beats: FS, GRS-NC, GRS, (GES), the exact "
                                   "linear-assignment optimum at speed 0, and at 7 mm/s an achievable "
                                   "assignment schedule and a lower bound valid for every pick order. "
                                   "Writes bounds.csv, bounds_summary.json (bounds_ga_history.csv).")
    _common(p)
    p.add_argument("--beats", type=int, default=None, help="single beats (default 200; quick 12)")
    p.add_argument("--ga-beats", type=int, default=None, help="beats also planned by the GA at speed 0 "
                                                              "(default 4; quick 0)")
    p.set_defaults(func=cmd_bound)

    p = sub.add_parser("calibrate", help="search the open scene parameters for the best fit to Tables 2-3",
                       description="Random search + cross-entropy refinement over a_max, R, dwells, start "
                                   "point, belt placement, box grid/pitch/position/numbering, vmapped; "
                                   "scored against Table 2 (means, SDs) and Table 3 (speed trend). Writes "
                                   "calibration.csv, calibration_top.csv, paper_fit.toml, max_gain.toml, "
                                   "calibration_summary.json.")
    _common(p)
    p.add_argument("--candidates", type=int, default=None, help="random candidates (default 800; quick 40)")
    p.add_argument("--generations", type=int, default=None, help="refinement generations (default 5; quick 2)")
    p.add_argument("--beats", type=int, default=None, help="common random beats per candidate (default 24; quick 8)")
    p.add_argument("--top-k", type=int, default=None, help="candidates re-scored on fresh beats (default 5)")
    p.add_argument("--write-preset", default=None, metavar="NAME",
                   help="also install the best fit as deltasort_jax/presets/NAME.toml (--scene NAME)")
    p.set_defaults(func=cmd_calibrate)

    p = sub.add_parser("figures", help="write the figures (Figs. 4, 6-9 analogues, lambda, matching speed, GA)",
                       description="Computes the figures' data with the simulator where no study wrote "
                                   "them (figures_*.csv, figures_summary.json), then draws out/figures/*.png "
                                   "from them and from the CSVs in --out where present (table3.csv, "
                                   "lambda_grid.csv, matching_speed.csv, bounds_ga_history.csv, bounds.csv).")
    _common(p)
    p.add_argument("--beats", type=int, default=None, help="beats per speed for Fig. 9 without table3.csv "
                                                           "(default 100; quick 16)")
    p.add_argument("--ga-beats", type=int, default=None, help="beats for the GA convergence plot when "
                                                              "bounds_ga_history.csv is absent (default 3)")
    p.set_defaults(func=cmd_figures)
