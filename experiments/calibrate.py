"""Calibrate the default ``paper`` scene: find a_max so that FS1's mean beat time at
7 mm/s over 1000 random single-beat layouts (seed 0) is 28.0 s (paper: 28.03 s).

All other open parameters keep their documented defaults (``deltasort_jax/model/scene.py``,
``docs/model.md#calibration``).
Beat time decreases monotonically in a_max, so a bisection finds it; every bisection
step evaluates the 1000 beats in one vmapped call (a_max is a traced parameter, so
nothing recompiles).

    python experiments/calibrate.py [--target 28.0] [--beats 1000] [--seed 0]
"""

from __future__ import annotations

import argparse
import json

import jax
import numpy as np

from deltasort_jax.engine.simulate import simulate_run_jit
from deltasort_jax.model.layouts import random_beats
from deltasort_jax.model.scene import Scene, make_params


def mean_beat_time(scene, layouts, a_max, policy="fs", order="bottom_to_top", speed=7.0):
    p = make_params(scene, order, speed, dtype=np.float64, a_max_mm_s2=a_max)
    return float(simulate_run_jit(layouts, p, policy=policy).beat_time_s.mean())


def calibrate(target=28.0, beats=1000, seed=0, lo=1e4, hi=1e6, iters=60, scene=None):
    jax.config.update("jax_enable_x64", True)
    scene = scene or Scene()
    layouts = random_beats(jax.random.PRNGKey(seed), scene, beats, dtype=np.float64)
    for _ in range(iters):
        mid = np.sqrt(lo * hi)
        if mean_beat_time(scene, layouts, mid) > target:
            lo = mid
        else:
            hi = mid
    a_max = float(np.round(0.5 * (lo + hi), 1))
    means = {}
    for name, pol, order in [("FS1", "fs", "bottom_to_top"), ("GRS1", "greedy", "bottom_to_top"),
                             ("FS2", "fs", "top_to_bottom"), ("GRS2", "greedy", "top_to_bottom")]:
        means[name] = mean_beat_time(scene, layouts, a_max, pol, order)
    return {"a_max_mm_s2": a_max, "target_s": target, "beats": beats, "seed": seed,
            "mean_beat_time_s_at_7mm_s": means}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--target", type=float, default=28.0)
    ap.add_argument("--beats", type=int, default=1000)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    print(json.dumps(calibrate(args.target, args.beats, args.seed), indent=2))


if __name__ == "__main__":
    main()
