"""Analysis subcommands: ``tune-lambda``, ``bound``, ``calibrate``, ``figures``.

Each writes its files into ``--out`` (default ``results/``), prints its Markdown
report section (:data:`deltasort_jax.report.analysis.SECTIONS`; the JSON summary with
``--json``), and shows a tqdm progress bar on stderr (``--no-progress`` turns it off).
The default sample sizes are those of :data:`deltasort_jax.studies.sizes.SIZES`.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from ..files import atomic_write_text, check_output_dir, check_output_file, json_text
from ..report import figures as figures_report
from ..report.analysis import SECTIONS
from ..runtime.sweeps import SEED_LIMIT, check_seed
from ..studies import bounds, calibration, figures, lambda_search
from ..studies.sizes import SIZES

# where ``calibrate --write-preset NAME`` installs NAME.toml (``--scene NAME`` finds it there)
PRESETS_DIR = Path(__file__).resolve().parents[1] / "presets"


def _common(p: argparse.ArgumentParser) -> None:
    p.add_argument("--scene", default=None, help="TOML scene file or preset name (default: paper)")
    p.add_argument("--seed", type=int, default=0, help=f"seed of every random draw, in [0, {SEED_LIMIT}) (default 0)")
    p.add_argument("--out", default="results", help="output folder (default results/)")
    p.add_argument("--quick", action="store_true", help="small samples (seconds, for smoke tests)")
    p.add_argument("--json", action="store_true", help="print the JSON summary instead of the report")
    p.add_argument("--no-progress", action="store_true", help="no progress bar on stderr")


def _size_text(value) -> str:
    if isinstance(value, tuple):
        return ",".join(f"{v:g}" for v in value)
    return f"{value:g}"


def _sizes(study: str, key: str) -> str:
    """``default F; quick Q`` for the help of a size (:data:`deltasort_jax.studies.sizes.SIZES`)."""
    full, quick = (SIZES[profile][study][key] for profile in ("full", "quick"))
    if key == "speeds":  # np.arange(start, stop, step) -> the inclusive 'start:stop:step' of --speeds
        full, quick = (f"{a[0]:g}:{a[-1]:g}:{s[2]:g}" for s in (full, quick) for a in [np.arange(*s)])
    else:
        full, quick = _size_text(full), _size_text(quick)
    return f"default {full}" if full == quick else f"default {full}; quick {quick}"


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
        try:
            a, b, step = (float(v) for v in text.split(":"))
        except ValueError as exc:
            raise ValueError(f"speeds must be 'start:stop:step' or a comma list, got {text!r}") from exc
        if step <= 0 or b < a:
            raise ValueError(f"speeds range needs stop >= start and step > 0, got {text!r}")
        return list(np.round(np.arange(a, b + step / 2, step), 6))
    return _floats(text, "speeds")


def _finish(args, section: str, summary: dict) -> int:
    """Print the JSON summary (``--json``) or the study's report section (``SECTIONS[section]``)."""
    if args.json:
        print(json_text(summary, default=str))
    else:
        print(SECTIONS[section](args.out))
    return 0


def _check_out(args) -> None:
    """``--out`` is a writable folder (created by the study), checked before any work."""
    check_output_dir(args.out, "out")


def cmd_tune_lambda(args) -> int:
    _check_out(args)
    check_seed(args.seed)
    lams = _floats(args.lambdas, "lambdas")
    if lams is not None and any(v < 0 for v in lams):
        raise ValueError(f"lambdas must be >= 0, got {lams}")
    summary = lambda_search.run(
        args.out, quick=args.quick, seed=args.seed, progress=not args.no_progress, scene=args.scene,
        beats=_positive("beats", args.beats, 2), seeds=_positive("seeds", args.seeds),
        speeds=_speeds(args.speeds), lambdas=lams, steps=_positive("steps", args.steps))
    return _finish(args, "lambda_search", summary)


def cmd_bound(args) -> int:
    _check_out(args)
    check_seed(args.seed)
    summary = bounds.run(args.out, quick=args.quick, seed=args.seed, progress=not args.no_progress,
                         scene=args.scene, beats=_positive("beats", args.beats),
                         ga_beats=_positive("ga-beats", args.ga_beats, 0))
    return _finish(args, "bounds", summary)


def cmd_calibrate(args) -> int:
    check_seed(args.seed)
    if args.write_preset is not None and not args.write_preset.replace("_", "").isalnum():
        raise ValueError(f"write-preset must be a name of letters, digits and _, got {args.write_preset!r}")
    _check_out(args)
    preset = None
    if args.write_preset:
        preset = check_output_file(PRESETS_DIR / f"{args.write_preset}.toml", "--write-preset",
                                   (("--scene", args.scene),))
    summary = calibration.run(
        args.out, quick=args.quick, seed=args.seed, progress=not args.no_progress, scene=args.scene,
        n_random=_positive("candidates", args.candidates),
        generations=_positive("generations", args.generations, 0),
        beats=_positive("beats", args.beats, 2), top_k=_positive("top-k", args.top_k))
    if preset is not None:
        text = (Path(args.out) / "paper_fit.toml").read_text().replace(
            'name = "paper_fit"', f'name = "{args.write_preset}"')
        atomic_write_text(preset, text)
        summary["preset_written"] = str(preset)
    return _finish(args, "calibration", summary)


def cmd_figures(args) -> int:
    _check_out(args)
    check_seed(args.seed)
    summary = figures.run(args.out, quick=args.quick, seed=args.seed, progress=not args.no_progress,
                          scene=args.scene, beats=_positive("beats", args.beats, 2),
                          ga_beats=_positive("ga-beats", args.ga_beats))
    written = figures_report.plot_all(args.out)
    if not args.json:
        print("\n".join(str(Path(args.out) / "figures" / f) for f in written))
    return _finish(args, "figures", summary)


def register(sub) -> None:
    p = sub.add_parser("tune-lambda", help="lambda x belt-speed grid (exact) and an optax tuner (surrogate)",
                       description="Continuous greedy runs over lambda x belt speed x order x stream (one "
                                   "compiled program), then Adam on log lambda with the softmin surrogate, "
                                   "scored again exactly. Writes lambda_grid.csv, lambda_runs.csv, "
                                   "lambda_tuning.csv, lambda_summary.json.")
    _common(p)
    p.add_argument("--beats", type=int, default=None,
                   help=f"beats per continuous run ({_sizes('lambda_search', 'beats')})")
    p.add_argument("--seeds", type=int, default=None,
                   help=f"random streams ({_sizes('lambda_search', 'seeds')})")
    p.add_argument("--speeds", default=None, help="belt speeds 'start:stop:step' or a comma list "
                                                  f"({_sizes('lambda_search', 'speeds')})")
    p.add_argument("--lambdas", default=None, help=f"comma list ({_sizes('lambda_search', 'lambdas')})")
    p.add_argument("--steps", type=int, default=None, help=f"Adam steps ({_sizes('lambda_search', 'steps')})")
    p.set_defaults(func=cmd_tune_lambda)

    p = sub.add_parser("bound", help="exact static optimum, moving-belt achievable schedule and lower bound",
                       description="On the same random single beats: FS, GRS-NC, GRS, (GES), the exact "
                                   "linear-assignment optimum at speed 0, and at 7 mm/s an achievable "
                                   "assignment schedule and a lower bound valid for every pick order. "
                                   "Writes bounds.csv, bounds_summary.json (bounds_ga_history.csv).")
    _common(p)
    p.add_argument("--beats", type=int, default=None, help=f"single beats ({_sizes('bounds', 'beats')})")
    p.add_argument("--ga-beats", type=int, default=None,
                   help=f"beats also planned by the GA at speed 0 ({_sizes('bounds', 'ga_beats')})")
    p.set_defaults(func=cmd_bound)

    p = sub.add_parser("calibrate", help="search the open scene parameters for the best fit to Tables 2-3",
                       description="Random search + cross-entropy refinement over a_max, R, dwells, start "
                                   "point, belt placement, box grid/pitch/position/numbering, vmapped; "
                                   "scored against Table 2 (means, SDs) and Table 3 (speed trend). Writes "
                                   "calibration.csv, calibration_top.csv, paper_fit.toml, max_gain.toml, "
                                   "calibration_summary.json.")
    _common(p)
    p.add_argument("--candidates", type=int, default=None,
                   help=f"random candidates ({_sizes('calibration', 'n_random')})")
    p.add_argument("--generations", type=int, default=None,
                   help=f"refinement generations ({_sizes('calibration', 'generations')})")
    p.add_argument("--beats", type=int, default=None,
                   help=f"common random beats per candidate ({_sizes('calibration', 'beats')})")
    p.add_argument("--top-k", type=int, default=None,
                   help=f"candidates re-scored on fresh beats ({_sizes('calibration', 'top_k')})")
    p.add_argument("--write-preset", default=None, metavar="NAME",
                   help="also install the best fit as deltasort_jax/presets/NAME.toml (--scene NAME)")
    p.set_defaults(func=cmd_calibrate)

    p = sub.add_parser("figures",
                       help="write the figures (Figs. 4, 6-9 analogues, lambda, matching speed, GA)",
                       description="Computes the figures' data with the simulator where no study wrote "
                                   "them (figures_*.csv, figures_summary.json), then draws out/figures/*.png "
                                   "from them and from the CSVs in --out where present (table3.csv, "
                                   "lambda_grid.csv, matching_speed.csv, bounds_ga_history.csv, bounds.csv).")
    _common(p)
    p.add_argument("--beats", type=int, default=None,
                   help=f"beats per speed for Fig. 9 without table3.csv ({_sizes('figures', 'beats')})")
    p.add_argument("--ga-beats", type=int, default=None,
                   help="beats for the GA convergence plot when bounds_ga_history.csv is absent "
                        f"({_sizes('figures', 'ga_beats')})")
    p.set_defaults(func=cmd_figures)
