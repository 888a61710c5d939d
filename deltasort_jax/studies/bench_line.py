"""The line's benchmark (``deltasort bench --line --robots K``): robot decisions per second of a
line beside the single-robot engine's, in one run.

Timed on the same machine in one process: (1) the single-robot engine in continuous mode
(:func:`deltasort_jax.engine.simulate.simulate_run`, ``streams`` streams of ``boxes`` beats),
(2) a line of K robots in the beat scope (:func:`deltasort_jax.engine.line.simulate_line_beats`,
streams of ``K * boxes`` beats: ``boxes`` boxes per robot) and (3) the same line in the window
scope (:func:`deltasort_jax.engine.line.simulate_line_window`, the ``free`` rule unless
``sharing`` says otherwise). A *decision* is one step of the robot that decides: a slot
step of the beat engine, a pick or a wait of the window loop. All runs go through
:func:`deltasort_jax.runtime.parallel.batch_apply` in chunks of ``chunk`` streams (memory
bounded for any batch). ``line_cost_ratio`` is the single robot's decisions per second over
the line's (the issue's target: at most 2).
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np

from ..engine.line import item_owners, simulate_line_beats, simulate_line_window
from ..engine.simulate import simulate_run
from ..model.scene import make_params
from ..runtime.line import line_params, line_spec, make_line, sorted_stream
from ..runtime.parallel import batch_apply
from ..runtime.sweeps import beats_for_seeds
from .bench import best_of, device_info
from .context import check_count

DEFAULT_STREAMS = 1000
DEFAULT_BOXES = 50
DEFAULT_CHUNK = 100


@functools.cache
def _single_fn(policy: str):
    def fn(layout, params):
        r = simulate_run(layout, params, policy, "continuous")
        return {"missed": r.misses.sum(), "decisions": jnp.asarray(r.events.item.size, jnp.int32)}

    return fn


@functools.cache
def _beats_fn(spec):
    def fn(layout, params, lp):
        r = simulate_line_beats(layout, params, lp, spec).result
        return {"missed": r.misses.sum(), "decisions": jnp.asarray(r.events.item.size, jnp.int32)}

    return fn


@functools.cache
def _window_fn(spec):
    def fn(items, owner, params, lp):
        r = simulate_line_window(items, params, lp._replace(owner=owner), spec)
        return {"missed": jnp.isfinite(r.lost_t).sum(), "decisions": r.steps, "picks": (r.robot >= 0).sum(),
                "overflow": r.overflow | r.capped}

    return fn


def bench_line(scene, *, robots: int = 3, streams: int = DEFAULT_STREAMS, boxes: int = DEFAULT_BOXES,
               policy: str = "greedy", sharing: str = "free", speed: float | None = None, seed: int = 0,
               repeats: int = 2, chunk: int = DEFAULT_CHUNK, devices: int | None = None) -> dict:
    """Time a line of ``robots`` robots against the single robot (float32); module docstring.

    ``speed`` defaults to K times the scene's belt speed (the line's share of the flow per robot
    as the single robot's).

    Returns:
        A JSON-able dict: decisions per second of the single robot, of the line in the beat
        scope and in the window scope, their ratios, the sizes and the device.
    """
    robots = check_count("--robots", robots, 1, 16)
    streams = check_count("--batch (streams)", streams, 1, 10_000_000)
    boxes = check_count("--beats (boxes per robot)", boxes, 1, 100_000)
    repeats = check_count("--repeats", repeats, 1, 100)
    chunk = min(check_count("chunk", chunk, 1, 100_000), streams)
    speed = float(scene.belt_speed_mm_s) * robots if speed is None else float(speed)
    params = make_params(scene, "bottom_to_top", speed, dtype=np.float32)
    common = dict(chunk_size=chunk, min_chunk=chunk, devices=devices)
    seeds = seed + np.arange(streams)
    single = beats_for_seeds(seeds, scene, boxes, True, np.float32)
    p1 = make_params(scene, "bottom_to_top", float(scene.belt_speed_mm_s), dtype=np.float32)
    t_single, out1 = best_of(lambda: batch_apply(_single_fn(policy), (single,), (p1,), **common), repeats)
    lay = beats_for_seeds(seeds, scene, boxes * robots, True, np.float32)
    beat_cfg = make_line(scene, robots, scope="beat", policy=policy)
    spec_b = line_spec(scene, beat_cfg)
    lp_b = line_params(scene, beat_cfg, None, np.float32)
    t_beat, out_b = best_of(lambda: batch_apply(_beats_fn(spec_b), (lay,), (params, lp_b), **common), repeats)
    win_cfg = make_line(scene, robots, scope="window", sharing=sharing, policy=policy,
                        **({"quota": [1.0 / robots] * robots} if sharing == "quota" else {}))
    items, _ = sorted_stream(lay)
    owner = item_owners(items[..., 1], win_cfg.sharing, robots, win_cfg.quota, win_cfg.lanes_y_mm)
    spec_w = line_spec(scene, win_cfg, items)
    lp_w = line_params(scene, win_cfg, None, np.float32)
    t_win, out_w = best_of(lambda: batch_apply(_window_fn(spec_w), (items, owner), (params, lp_w), **common), repeats)
    if np.any(out_w["overflow"]):
        raise RuntimeError("a line window overflowed its buffer or ran out of decisions")
    d1 = float(np.sum(out1["decisions"]))
    db = float(np.sum(out_b["decisions"]))
    dw = float(np.sum(out_w["decisions"]))
    single_rate, beat_rate, win_rate = d1 / t_single, db / t_beat, dw / t_win
    return {
        "bench": "line", "robots": robots, "policy": policy, "sharing_window": sharing, "streams": streams,
        "boxes_per_robot": boxes, "belt_speed_mm_s": speed, "chunk_streams": chunk,
        "window_items": spec_w.window_items,
        "single_s": t_single, "single_decisions": int(d1), "single_decisions_per_s": single_rate,
        "line_beat_s": t_beat, "line_beat_decisions": int(db), "line_beat_decisions_per_s": beat_rate,
        "line_window_s": t_win, "line_window_decisions": int(dw), "line_window_decisions_per_s": win_rate,
        "line_window_picks_per_s": float(np.sum(out_w["picks"])) / t_win,
        "line_cost_ratio_beat": single_rate / beat_rate, "line_cost_ratio_window": single_rate / win_rate,
        "line_cost_ratio_target": 2.0,
        "missed_single": int(np.sum(out1["missed"])), "missed_line_beat": int(np.sum(out_b["missed"])),
        "missed_line_window": int(np.sum(out_w["missed"])),
        "repeats": repeats, "dtype": "float32", "devices": len(jax.devices()) if devices is None else devices,
        **device_info(),
    }
