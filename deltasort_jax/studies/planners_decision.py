"""Look-ahead study 4: decision time of the planners on one line (batch 1).

A planner that re-plans at every pick must decide within a pick cycle: the paper's
real-time budget of ``60 / 140 = 0.4286`` s per pick cycle (60 s over 140 picks a
minute; :data:`BUDGET_S`). For each planner and setting
the beats are run decision by decision in Python, one line at a time: each decision
(the candidates, the planner's rule) is one jitted call timed with
``block_until_ready`` after a warm-up (compilation excluded); the engine's step then
executes the choice. ``exact`` plans a whole beat once at its start: its time per
beat is reported. The robot's clock and the wall clock are unrelated (the simulation
does not wait for the planner). Settings: the ``fixed_dropoff`` preset with 20 items
per beat at 150 mm/s, and the paper scene (60 items) at 7 mm/s; the gain is the beat
time's over FIFO (FS) on the same beats (a few beats: a rough figure; study 1 has the
statistics). Writes ``planners_decision.csv`` and ``planners_decision_summary.json``.

XLA:CPU runs these small programs on one thread; the machine is shared, so p99 carries
the noise of other processes.
"""

from __future__ import annotations

import functools
import json
import time
from pathlib import Path

import jax
import numpy as np
import pandas as pd

from ..engine.simulate import simulate_run_jit
from ..files import atomic_write_csv, atomic_write_text, json_text
from ..model.layouts import random_beats
from ..model.scene import Scene, make_params
from ..planners import configure, get_planner, lookahead, resolve_params
from ..planners.lookahead.common import decision_state, engine_step, pad_beat, slot_at, start_carry
from ..runtime.sweeps import check_seed
from .context import check_count
from .han_oneshot import dropoff_scene
from .sizes import SIZES, profile_for

SUMMARY = "planners_decision_summary.json"
BUDGET_S = 60.0 / 140.0
RULES = {"dp": lookahead.dp.decide, "rollout": lookahead.rollout.decide, "beam": lookahead.beam.decide}


def settings(quick: bool):
    """(scene label, scene, belt speed, [(label, planner, config)]); the quick profile
    times ``dp`` W = 5 on 12 items only."""
    drop = [("dp W=5", "dp", configure("dp", window=5)), ("dp W=9", "dp", configure("dp", window=9)),
            ("dp W=12", "dp", configure("dp", window=12)), ("rollout", "rollout", configure("rollout")),
            ("beam", "beam", configure("beam")), ("exact (per beat)", "exact", configure("exact"))]
    paper = [("dp W=9", "dp", configure("dp", window=9)), ("dp W=12", "dp", configure("dp", window=12)),
             ("rollout", "rollout", configure("rollout")), ("beam", "beam", configure("beam"))]
    if quick:
        return [("fixed_dropoff n=12", dropoff_scene(12), 150.0, drop[:1])]
    return [("fixed_dropoff n=20", dropoff_scene(20), 150.0, drop), ("paper n=60", Scene(), 7.0, paper)]


@functools.cache
def _decision_fn(name: str, static, wait: bool):
    rule = RULES[name]

    @jax.jit
    def one(carry, items_xy, params, pp):
        beat = pad_beat(items_xy, params)
        t, cand, done = decision_state(carry, beat, params, wait)
        return rule(carry, beat, t, cand, done, params=params, static=static, planner_params=pp, wait=wait)

    return one


@functools.cache
def _advance_fn(wait: bool):
    @jax.jit
    def adv(carry, items_xy, params, j):
        beat = pad_beat(items_xy, params)
        return engine_step(carry, beat, params, j, slot_at(params, carry.step), wait)[0]

    return adv


@functools.cache
def _start_fn():
    return jax.jit(lambda items_xy, params: start_carry(pad_beat(items_xy, params), params, 0.0, None))


@functools.cache
def _plan_fn(static):
    planner = get_planner("exact")
    return jax.jit(lambda items_xy, params, pp: planner.plan_beat(None, items_xy, params, static, pp, t0=0.0,
                                                                   robot_xy=None, wait=False))


def time_line(name: str, config, layout, params):
    """Run ``layout``'s beats one decision at a time; returns (decision wall times (D,) s,
    beat times (K,) s, items lost (K,))."""
    planner = get_planner(name)
    config = planner.resolve(config)
    static = planner.static_of(config)
    pp = resolve_params(planner, config, np.asarray(params.belt_speed_mm_s).dtype)
    times, beat_times, misses = [], [], []
    if name == "exact":
        plan = _plan_fn(static)
        jax.block_until_ready(plan(layout[0], params, pp))  # compile
        for xy in layout:
            t0 = time.perf_counter()
            out = jax.block_until_ready(plan(xy, params, pp))
            times.append(time.perf_counter() - t0)
            res = simulate_run_jit(xy[None], params, np.asarray(out.priority)[None], policy="order")
            beat_times.append(float(res.beat_time_s[0]))
            misses.append(int(res.misses[0]))
        return np.asarray(times), np.asarray(beat_times), np.asarray(misses)
    decide, adv = _decision_fn(name, static, False), _advance_fn(False)
    m = layout.shape[1]
    first = True
    for xy in layout:
        carry = _start_fn()(xy, params)
        for _ in range(m):
            if first:  # compile both programs outside the timing
                jax.block_until_ready(adv(carry, xy, params, decide(carry, xy, params, pp)))
                first = False
            t0 = time.perf_counter()
            j = jax.block_until_ready(decide(carry, xy, params, pp))
            times.append(time.perf_counter() - t0)
            carry = adv(carry, xy, params, j)
        beat_times.append(float(carry.t))
        misses.append(m - int(carry.filled))
    return np.asarray(times), np.asarray(beat_times), np.asarray(misses)


def run(out_dir, *, quick: bool = False, seed: int = 0, progress: bool = False, scene: Scene | None = None,
        beats=None) -> dict:
    """Study 4 (module docstring).

    Args:
        out_dir: where the files go.
        quick: the quick profile (fewer settings and beats).
        seed: the beats are ``random_beats(PRNGKey(seed), ...)``.
        progress: unused.
        scene: ignored (the settings' scenes are fixed).
        beats: beats per setting (default :data:`deltasort_jax.studies.sizes.SIZES`).
    """
    sizes = SIZES[profile_for(quick)]["planners_decision"]
    beats = check_count("beats", sizes["beats"] if beats is None else beats, 1, 10_000)
    seed = check_seed(seed)
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    rows = []
    for label, sc, speed, runs in settings(quick):
        params = make_params(sc, "bottom_to_top", speed, dtype=np.float32)
        layout = np.asarray(random_beats(jax.random.PRNGKey(seed), sc, beats, dtype=np.float32))
        fs_run = simulate_run_jit(layout, params, policy="fs")
        fs, fs_miss = np.asarray(fs_run.beat_time_s, np.float64), np.asarray(fs_run.misses)
        for setting, name, cfg in runs:
            dt, bt, miss = time_line(name, cfg, layout, params)
            p50, p99 = float(np.percentile(dt, 50)), float(np.percentile(dt, 99))
            rows.append({
                "scene": label, "belt_speed_mm_s": speed, "setting": setting, "planner": name,
                "decisions": int(dt.size), "beats": beats, "p50_ms": 1e3 * p50, "p99_ms": 1e3 * p99,
                "max_ms": 1e3 * float(dt.max()), "budget_ms": 1e3 * BUDGET_S, "real_time": bool(p99 <= BUDGET_S),
                "mean_beat_time_s": float(bt.mean()), "mean_misses": float(miss.mean()),
                "fs_mean_beat_time_s": float(fs.mean()),
                "fs_mean_misses": float(fs_miss.mean()),
                "gain_over_fs_pct": 100.0 * (fs.mean() - bt.mean()) / fs.mean(),
            })
    df = pd.DataFrame(rows)
    atomic_write_csv(out_dir / "planners_decision.csv", df)
    summary = {"budget_s": BUDGET_S, "beats": beats, "seed": seed, "rows": json.loads(df.to_json(orient="records")),
               "device": str(jax.devices()[0])}
    atomic_write_text(out_dir / SUMMARY, json_text(summary) + "\n")
    return {"p99_ms": {f"{r['scene']}: {r['setting']}": round(r["p99_ms"], 3) for r in rows}}
