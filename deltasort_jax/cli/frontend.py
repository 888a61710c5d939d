"""The ``vision`` command: the camera and the location filter measured against the
truth (``docs/formats.md#vision-json``)."""

from __future__ import annotations

import sys
import time

import numpy as np

from ..engine.frontend import CAUSES, check_vision
from ..engine.streams import check_stream
from ..files import json_text
from ..model.scene import ORDERS, load_scene, make_params
from ..runtime.frontend import simulate_design_streams
from ..runtime.sweeps import SEED_LIMIT, Design, check_seed
from ..studies.context import check_count
from .args import add_stream_args, stream_spec
from .core import add_run_args, warn_lines


def vision_summary(res: dict, mode: str) -> dict:
    """The ``vision --json`` object of a sweep's rows (:func:`runtime.frontend.sensed_kernel` fields):
    totals, and ``per_stream`` lists."""
    ints = ("detections", "tracks", "duplicate_tracks", "merged_items", "undetected_items", "overflow_tracks")
    missed = res["misses"].sum(axis=1) if mode == "single" else res["missed_items"]
    attempts = res["attempts"].astype(np.int64)
    causes = res["misses_by_cause"].astype(np.int64)
    n_items = res["items"]
    out = {
        "streams": int(missed.shape[0]),
        "items": int(n_items.sum()),
        "frames": int(res["frames"].sum()),
        **{k: int(res[k].sum()) for k in ints},
        **pooled_errors(res["track_errors_mm"]),
        "pick_attempts": int(attempts.sum()),
        "pick_success_rate": float(attempts[:, 0].sum() / attempts.sum()) if attempts.sum() else None,
        "picked": int(attempts[:, 0].sum()),
        "pick_failed": int(attempts[:, 1].sum()),
        "phantom": int(attempts[:, 2].sum()),
        "missed": int(missed.sum()),
        "misses_by_cause": {c: int(causes[:, i].sum()) for i, c in enumerate(CAUSES)},
        "per_stream": {
            "items": n_items.astype(int).tolist(),
            "tracks": res["tracks"].astype(int).tolist(),
            "duplicate_tracks": res["duplicate_tracks"].astype(int).tolist(),
            "merged_items": res["merged_items"].astype(int).tolist(),
            "undetected_items": res["undetected_items"].astype(int).tolist(),
            "position_error_mm_mean": [_f(v) for v in res["position_error_mm_mean"]],
            "position_error_mm_p99": [_f(v) for v in res["position_error_mm_p99"]],
            "missed": missed.astype(int).tolist(),
        },
    }
    return out


def _f(v) -> float | None:
    v = float(v)
    return round(v, 6) if np.isfinite(v) else None


def pooled_errors(errors) -> dict:
    """Mean and p99 of the track position errors of all streams pooled, mm (None without tracks)."""
    e = np.asarray(errors, np.float64).ravel()
    e = e[np.isfinite(e)]
    if not e.size:
        return {"position_error_mm_mean": None, "position_error_mm_p99": None}
    return {"position_error_mm_mean": float(e.mean()), "position_error_mm_p99": float(np.percentile(e, 99.0))}


def cmd_vision(args) -> int:
    scene = load_scene(args.scene)
    speed = scene.belt_speed_mm_s if args.speed is None else args.speed
    check_seed(args.seed)
    seeds = check_count("--seeds", args.seeds, 1, 1_000_000)
    if args.seed + seeds > SEED_LIMIT:
        raise ValueError(f"--seed + --seeds must be <= {SEED_LIMIT}")
    beats = check_count("--beats", args.beats if args.beats is not None else (50 if args.mode == "continuous" else 10),
                        1, 100_000)
    if args.order not in ORDERS:
        raise ValueError(f"--order must be one of {ORDERS}, got {args.order!r}")
    make_params(scene, args.order, speed)  # validates the speed for the scene
    spec = check_stream(stream_spec(args), scene, args.mode, speed)
    warn_lines(check_vision(scene, spec, speed))
    design = Design(np.arange(args.seed, args.seed + seeds), speed, ORDERS.index(args.order), scene.lambda_)
    t0 = time.perf_counter()
    res = simulate_design_streams("vision", scene, args.policy, args.mode, beats, design, spec=spec, vision=True,
                                  chunk_size=min(seeds, 64 if args.mode == "single" else 16),
                                  progress=sys.stderr.isatty())
    out = {"policy": args.policy, "order": args.order, "mode": args.mode, "belt_speed_mm_s": speed,
           "stream": spec.label(), "beats": beats, "seed": args.seed, **vision_summary(res, args.mode),
           "wall_s": round(time.perf_counter() - t0, 3)}
    if args.json:
        print(json_text(out))
    else:
        print(f"{out['streams']} streams, {out['items']} items, {out['tracks']} tracks "
              f"({out['duplicate_tracks']} duplicate), merged {out['merged_items']}, undetected "
              f"{out['undetected_items']}, position error mean {out['position_error_mm_mean']} mm; "
              f"pick success {out['pick_success_rate']}, misses {out['misses_by_cause']}")
    return 0


def register(sub) -> None:
    p = sub.add_parser("vision", help="the camera and the location filter against the truth (JSON)")
    add_run_args(p, lam=False)
    add_stream_args(p)
    p.add_argument("--mode", default="single", help="single or continuous")
    p.add_argument("--beats", type=int, default=None, help="beats per stream (default 10 single / 50 continuous)")
    p.add_argument("--seeds", type=int, default=1, help="streams: seeds --seed .. --seed + seeds - 1")
    p.add_argument("--json", action="store_true", help="print JSON (docs/formats.md#vision-json)")
    p.set_defaults(func=cmd_vision)
