"""The front end's benchmark (``deltasort bench --vision``): streams filtered per second,
and sensed continuous runs beside perfect-sensing runs of the same streams.

Timed, in one process and one run: (1) the camera and the location filter alone
(:func:`deltasort_jax.runtime.frontend.filter_kernel`; ``filter_s`` with the default
certified per-item path, ``filter_scan_s`` with the per-detection scan and
``filter_frames_s`` with the frame-synchronous path, the same values), (2) the engine's continuous
runs with perfect sensing (:func:`deltasort_jax.engine.simulate.simulate_run`) and (3)
the whole sensed run (:func:`deltasort_jax.engine.frontend.vision_run`: camera, filter,
engine on the tracks, outcome), each over the same ``streams`` streams of ``beats``
beats, through :func:`deltasort_jax.runtime.parallel.batch_apply` in chunks of
``chunk`` streams (memory: one chunk's detections and tracks at a time; a batch of
any size, e.g. 100,000 beats, runs in bounded memory). ``front_end_share`` is
``(t_sensed - t_engine) / t_engine``: what the front end adds to the engine's time
(the issue's target: at most 0.3).
"""

from __future__ import annotations

import functools

import jax
import numpy as np

from ..engine.frontend import vision_run
from ..engine.simulate import simulate_run
from ..engine.streams import StreamSpec, check_stream
from ..engine.vision import vision_sizes
from ..model.scene import make_params
from ..runtime.frontend import camera_keys, filter_kernel, stream_layouts_for_seeds, vision_rows
from ..runtime.parallel import batch_apply
from .bench import best_of, device_info
from .context import check_count

DEFAULT_STREAMS = 1000
DEFAULT_BEATS = 50
DEFAULT_CHUNK = 50


@functools.cache
def _engine_fn(policy: str):
    def fn(layout, params):
        r = simulate_run(layout, params, policy, "continuous")
        return {"missed": r.misses.sum(), "t_end": r.t_end_s[-1]}

    return fn


@functools.cache
def _sensed_fn(policy: str, sizes):
    def fn(layout, key, vp, params):
        r = vision_run(key, layout, params, vp, sizes, policy, "continuous")
        return {"missed": (r.cause >= 0).sum(), "t_end": r.result.t_end_s.max()}

    return fn


def bench_vision(scene, *, streams: int = DEFAULT_STREAMS, beats: int = DEFAULT_BEATS, policy: str = "greedy",
                 speed: float = 7.0, seed: int = 0, repeats: int = 2, chunk: int = DEFAULT_CHUNK,
                 spec: StreamSpec | None = None, devices: int | None = None) -> dict:
    """Time the front end against the engine on the same streams (float32); see the module docstring.

    Returns:
        A JSON-able dict: ``streams``, ``beats``, ``items``; ``filter_s``,
        ``streams_filtered_per_s``, ``items_filtered_per_s``, ``filter_scan_s``, ``filter_frames_s``; ``engine_s``,
        ``engine_beats_per_s``; ``sensed_s``, ``sensed_beats_per_s``;
        ``front_end_share``; the misses of both runs; device and sizes.
    """
    streams = check_count("--batch (streams)", streams, 1, 10_000_000)
    beats = check_count("--beats", beats, 1, 100_000)
    chunk = min(check_count("chunk", chunk, 1, 100_000), streams)
    repeats = check_count("--repeats", repeats, 1, 100)
    spec = StreamSpec("uniform", non_overlapping=True) if spec is None else spec
    check_stream(spec, scene, "continuous", speed)
    n = scene.items_per_beat * beats
    sizes = vision_sizes(scene, n)
    seeds = seed + np.arange(streams)
    layouts = stream_layouts_for_seeds(seeds, scene, beats, spec, True, np.float32, np.full(streams, speed))
    keys = camera_keys(seeds)
    vp = vision_rows(scene, streams, np.float32)
    params = make_params(scene, "bottom_to_top", speed, dtype=np.float32)
    speeds = np.full(streams, speed, np.float32)
    common = dict(chunk_size=chunk, min_chunk=chunk, devices=devices)

    t_filter, _ = best_of(lambda: batch_apply(filter_kernel(sizes), (layouts, keys, speeds, vp), **common), repeats)
    t_scan, _ = best_of(lambda: batch_apply(filter_kernel(sizes, "scan"), (layouts, keys, speeds, vp), **common),
                        repeats)
    t_frames, _ = best_of(lambda: batch_apply(filter_kernel(sizes, "frames"), (layouts, keys, speeds, vp), **common),
                         repeats)
    t_engine, eng = best_of(lambda: batch_apply(_engine_fn(policy), (layouts,), (params,), **common), repeats)
    t_sensed, sen = best_of(lambda: batch_apply(_sensed_fn(policy, sizes), (layouts, keys, vp), (params,), **common),
                           repeats)
    total_beats = streams * beats
    return {
        "bench": "vision", "policy": policy, "stream": spec.label(), "belt_speed_mm_s": speed,
        "streams": streams, "beats": beats, "items": streams * n, "chunk_streams": chunk,
        "frames_per_item": sizes.frames_per_item, "track_window": sizes.track_window,
        "track_capacity": sizes.track_capacity,
        "filter_s": t_filter, "streams_filtered_per_s": streams / t_filter, "items_filtered_per_s": streams * n / t_filter,
        "filter_scan_s": t_scan, "filter_frames_s": t_frames,
        "engine_s": t_engine, "engine_beats_per_s": total_beats / t_engine,
        "sensed_s": t_sensed, "sensed_beats_per_s": total_beats / t_sensed,
        "front_end_share": (t_sensed - t_engine) / t_engine, "front_end_share_target": 0.3,
        "missed_perfect": int(np.asarray(eng["missed"]).sum()), "missed_sensed": int(np.asarray(sen["missed"]).sum()),
        "repeats": repeats, "dtype": "float32", "devices": len(jax.devices()) if devices is None else devices,
        **device_info(),
    }
