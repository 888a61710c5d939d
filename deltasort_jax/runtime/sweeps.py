"""Long, resumable, sharded sweeps over layouts x belt speeds x placement orders.

The experiments (Tables 2-4, the matching speed) are all batches of one of two
programs: a single-beat simulation, or a continuous run of K beats, each for one
static policy. Everything else that varies -- the layout seed, the belt speed, the
placement order (slot coordinates), lambda -- is a *batched traced input*, so one
compiled program per (policy, mode, K, chunk shape) serves every table.

Guarantees of :func:`run_chunked` / :func:`run_sweep`:

* **Chunked, bounded memory.** The batch is cut into chunks of ``chunk_size``
  examples (the last one padded, so there is one compile). Layouts are drawn per
  chunk from their seeds, so memory stays O(chunk) for the simulation and O(n)
  scalars for the results, whatever the sample size.
* **Sharded.** Each chunk goes through :func:`deltasort_jax.runtime.parallel.batch_apply`,
  which shards its batch axis over a 1-D mesh of all JAX devices (CPU host devices
  here, GPUs elsewhere). Results do not depend on the device count (tested).
* **Resumable, never losing finished work.** Every finished chunk is written to
  ``<cache_dir>/<name>-<hash>/chunk_00012.npz`` atomically (a temporary file in the
  same directory, then ``os.replace``). The hash covers the sweep's configuration,
  its input arrays (seeds, speeds, ...) and the source of the simulator modules, so a
  changed model never reuses stale chunks. A killed sweep, rerun, loads the finished
  chunks and computes only the missing ones; its results are bit-identical to an
  uninterrupted run (tested by a real SIGKILL).

Layouts: example ``i`` with seed ``s_i`` uses ``random_beats(PRNGKey(s_i), scene, K,
stream)`` -- the layout ``deltasort simulate --seed s_i --beats K`` draws -- so any
row of any table can be replayed with the ``simulate`` command.

Several processes (:mod:`deltasort_jax.runtime.distributed`; ``deltasort --coordinator
HOST:PORT --num-processes N --process-id I ...``): every process runs the same sweep;
each chunk is split over all processes' devices by ``batch_apply`` and gathered to
all of them. Which chunks are finished is agreed first (a chunk is loaded only if
every process can read it, else it is recomputed), only process 0 writes chunk files
and outputs, and the cache key does not depend on the process or device count: a run
with another number of processes resumes from the same chunks.
"""

from __future__ import annotations

import functools
import hashlib
import importlib
import inspect
import json
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from tqdm import tqdm

from ..engine import policies as _policies
from ..engine import simulate as _simulate
from ..engine.policies import get_policy
from ..engine.simulate import simulate_run
from ..files import atomic_savez, atomic_write_text, json_text
from ..model import layouts as _layouts
from ..model import motion as _motion
from ..model import scene as _scene
from ..model.layouts import random_beats
from ..model.scene import ORDERS, check_belt_speed, make_params
from . import distributed
from .parallel import batch_apply, chunk_plan, get_devices

# Modules whose source defines the numbers a sweep produces (part of the cache key).
_SOURCE_MODULES = (_scene, _motion, _policies, _simulate, _layouts, sys.modules[__name__])
CACHE_FORMAT = 1


# ---------------------------------------------------------------------------------
# distributed switch, file writing
# ---------------------------------------------------------------------------------
def maybe_init_distributed() -> bool:
    """Join a multi-process run described by the ``DELTASORT_*`` environment variables
    (:func:`deltasort_jax.runtime.distributed.cluster_spec`), unless already done (the
    CLI does it from its global options first).

    Must run before any JAX computation. Returns True in a run of several processes.
    """
    if distributed.is_initialized():
        return distributed.is_multiprocess()
    return distributed.initialize(distributed.cluster_spec())


def is_writer() -> bool:
    """True on the process that writes files (process 0; always True alone)."""
    return distributed.is_writer()


# ---------------------------------------------------------------------------------
# cache keys
# ---------------------------------------------------------------------------------
@functools.cache
def source_hash(extra_modules: tuple[str, ...] = ()) -> str:
    """sha256 of the source files of the simulator modules and of ``extra_modules``
    (dotted names, e.g. a planner's ``modules``): each module's name, then its file."""
    h = hashlib.sha256()
    for module in _SOURCE_MODULES + tuple(importlib.import_module(name) for name in extra_modules):
        h.update(module.__name__.encode())
        h.update(Path(inspect.getsourcefile(module)).read_bytes())
    return h.hexdigest()


def policy_source_hash(policy: str) -> str | None:
    """sha256 of the file defining a policy from outside the package (a plugin), so
    that an edited plugin never reuses stale chunks; None for the built-in policies
    (their modules are in the source hash already)."""
    source = get_policy(policy).source
    if not source or Path(source).resolve().is_relative_to(Path(__file__).resolve().parents[1]):
        return None
    return hashlib.sha256(Path(source).read_bytes()).hexdigest()


def cache_key(name: str, config: dict, arrays: dict[str, np.ndarray] | None = None,
              extra_modules: tuple[str, ...] = ()) -> str:
    """Hex digest of a sweep's configuration, input arrays and simulator source."""
    h = hashlib.sha256()
    h.update(json.dumps({"name": name, "format": CACHE_FORMAT, "config": config},
                        sort_keys=True, default=str).encode())
    for key in sorted(arrays or {}):
        a = np.ascontiguousarray(arrays[key])
        h.update(f"{key}:{a.dtype.str}:{a.shape}".encode())
        h.update(a.tobytes())
    h.update(source_hash(tuple(extra_modules)).encode())
    return h.hexdigest()[:16]


# ---------------------------------------------------------------------------------
# the chunked, resumable loop
# ---------------------------------------------------------------------------------
def _load_chunk(path: Path | None, lo: int, hi: int) -> dict[str, np.ndarray] | None:
    """A finished chunk's arrays, or None (no cache, not there, unreadable, other bounds)."""
    if path is None or not path.exists():
        return None
    try:
        with np.load(path) as z:
            part = {f: z[f] for f in z.files if not f.startswith("__")}
            ok = int(z["__lo"]) == lo and int(z["__hi"]) == hi
    except Exception:  # unreadable: recompute it
        return None
    return part if ok else None


def _progress_bar(total: int, desc: str, progress: bool, unit: str):
    return tqdm(total=total, desc=desc, unit=unit, disable=not progress, file=sys.stderr,
                dynamic_ncols=True, leave=False)


def run_chunked(
    name: str,
    n: int,
    chunk_size: int,
    compute: Callable[[int, int], dict[str, np.ndarray]],
    *,
    config: dict | None = None,
    key_arrays: dict[str, np.ndarray] | None = None,
    cache_dir: str | Path | None = None,
    progress: bool = False,
    unit: str = "ex",
    extra_modules: tuple[str, ...] = (),
    timings: list | None = None,
) -> dict[str, np.ndarray]:
    """Run ``compute(lo, hi)`` over chunks ``[k C, (k+1) C)`` of ``range(n)``, resumably.

    Args:
        name: sweep name (the cache folder's prefix).
        n: number of examples.
        chunk_size: examples per chunk C (fixes the chunk boundaries; part of the key).
        compute: ``compute(lo, hi) -> {field: array with leading axis hi - lo}``.
        config: JSON-serialisable description of everything else the results depend
            on (scene, policy, dtype, ...); hashed into the cache key.
        key_arrays: input arrays (seeds, speeds, ...) hashed into the cache key.
        cache_dir: where chunk folders live; ``None`` disables caching.
        progress: show a tqdm bar on stderr.
        timings: if a list, ``(lo, hi, wall_s)`` of every chunk computed (not loaded)
            in this call is appended to it.
    Returns:
        ``{field: array (n, ...)}``, the chunks concatenated in order.
    """
    if not (isinstance(n, (int, np.integer)) and n >= 1):
        raise ValueError(f"n must be an integer >= 1, got {n}")
    if not (isinstance(chunk_size, (int, np.integer)) and chunk_size >= 1):
        raise ValueError(f"chunk_size must be an integer >= 1, got {chunk_size}")
    n, chunk_size = int(n), int(chunk_size)
    n_chunks = -(-n // chunk_size)
    folder = None
    if cache_dir is not None:
        full_config = {"n": n, "chunk_size": chunk_size, **(config or {})}
        key = cache_key(name, full_config, key_arrays, extra_modules)
        folder = Path(cache_dir) / f"{name}-{key}"
        if is_writer():
            folder.mkdir(parents=True, exist_ok=True)
            ignore = Path(cache_dir) / ".gitignore"
            if not ignore.exists():
                atomic_write_text(ignore, "*\n")
            meta = folder / "meta.json"
            if not meta.exists():
                atomic_write_text(meta, json_text({"name": name, "config": full_config},
                                                  indent=1, sort_keys=True, default=str))
    bounds = [(k * chunk_size, min((k + 1) * chunk_size, n)) for k in range(n_chunks)]
    paths = [None if folder is None else folder / f"chunk_{k:05d}.npz" for k in range(n_chunks)]
    parts = [_load_chunk(path, lo, hi) for path, (lo, hi) in zip(paths, bounds, strict=True)]
    # several processes: a chunk is reused only if every process could read it, so all
    # of them compute the same chunks (each chunk's computation is a collective)
    agreed = distributed.all_true([p is not None for p in parts], f"the finished chunks of {name}")
    parts = [p if ok else None for p, ok in zip(parts, agreed, strict=True)]
    bar = _progress_bar(n, name, progress and is_writer(), unit)
    try:
        for k, (lo, hi) in enumerate(bounds):
            path = paths[k]
            if parts[k] is not None:
                bar.update(hi - lo)
                continue
            t0 = time.perf_counter()
            part = {f: np.asarray(v) for f, v in compute(lo, hi).items()}
            wall = time.perf_counter() - t0
            for f, v in part.items():
                if v.shape[:1] != (hi - lo,):
                    raise ValueError(f"compute({lo}, {hi}) returned {f} with shape {v.shape}")
            if timings is not None:
                timings.append((lo, hi, wall))
            if path is not None and is_writer():
                atomic_savez(path, __lo=np.int64(lo), __hi=np.int64(hi), **part)
            parts[k] = part
            bar.update(hi - lo)
    finally:
        bar.close()
    fields = parts[0].keys()
    return {f: np.concatenate([p[f] for p in parts], axis=0) for f in fields}


def run_sweep(
    name: str,
    fn: Callable,
    make_batch: Callable[[np.ndarray], tuple],
    shared: tuple,
    n: int,
    *,
    chunk_size: int,
    devices: int | None = None,
    **kwargs: Any,
) -> dict[str, np.ndarray]:
    """A :func:`run_chunked` sweep of a per-example JAX function, sharded.

    Args:
        fn: per-example function ``fn(*example, *shared) -> {field: array}``; pass the
            same object every time (see :func:`run_kernel`) so it compiles once.
        make_batch: ``make_batch(idx (C,) int) -> tuple`` of batched inputs for the
            examples ``idx`` (e.g. layouts drawn from their seeds).
        shared: unbatched inputs (replicated on every device).
        n: number of examples.
        chunk_size: examples per chunk; every chunk is padded to the same length
            (a multiple of the device count) so the program compiles once.
        devices: devices to shard over (default: all).
        **kwargs: passed to :func:`run_chunked` (config, key_arrays, cache_dir, ...).
    """
    n_dev = len(get_devices(devices))
    width = chunk_plan(chunk_size, chunk_size, n_dev)

    def compute(lo: int, hi: int) -> dict[str, np.ndarray]:
        idx = np.arange(lo, lo + width).clip(max=hi - 1)  # pad with the chunk's last example
        out = batch_apply(fn, make_batch(idx), shared, chunk_size=width, devices=devices)
        return {f: np.asarray(v)[: hi - lo] for f, v in out.items()}

    return run_chunked(name, n, chunk_size, compute, **kwargs)


# ---------------------------------------------------------------------------------
# layouts from seeds, the two simulation kernels
# ---------------------------------------------------------------------------------
def beats_for_seeds(seeds, scene, n_beats: int, stream: bool, dtype=np.float32) -> np.ndarray:
    """Layouts (B, n_beats, N, 2) with ``out[i] == random_beats(PRNGKey(seeds[i]), ...)``.

    Drawn eagerly (op by op, no fusion), so the coordinates are bit-identical to those
    the ``simulate`` command draws for the same seed.
    """
    seeds = np.asarray(seeds)
    keys = jax.vmap(jax.random.PRNGKey)(seeds.astype(np.uint32))  # the keys PRNGKey(int) gives
    out = jax.vmap(lambda k: random_beats(k, scene, n_beats, stream, dtype))(keys)
    return np.asarray(out)


@functools.cache
def run_kernel(policy: str, mode: str) -> Callable:
    """Per-example function for :func:`run_sweep` (cached: one object per policy, mode).

    ``fn(layout (K, N, 2), speed (), slots (N, 2), lam (), params) -> dict``: the
    layout simulated with ``params`` whose belt speed, slots and lambda are replaced by
    the batched values. Outputs: ``single`` -- ``beat_time_s`` (K,), ``misses`` (K,),
    ``strokes_mm`` (K,); ``continuous`` -- ``total_time_s`` () (end of the last
    beat), ``missed_items`` (), ``mean_beat_time_s`` (), ``first_miss_beat`` ()
    (-1 if none).
    """
    def fn(layout, speed, slots, lam, params):
        dt = params.belt_speed_mm_s.dtype
        p = params._replace(belt_speed_mm_s=speed.astype(dt), slots_mm=slots.astype(dt),
                            lam=lam.astype(dt))
        res = simulate_run(layout, p, policy, mode)
        if mode == "single":
            return {"beat_time_s": res.beat_time_s, "misses": res.misses.astype(jnp.int32),
                    "strokes_mm": res.strokes_mm}
        missed = res.misses > 0
        return {
            "total_time_s": res.t_end_s[-1],
            "missed_items": jnp.sum(res.misses).astype(jnp.int32),
            "mean_beat_time_s": jnp.mean(res.beat_time_s),
            "first_miss_beat": jnp.where(missed.any(), jnp.argmax(missed), -1).astype(jnp.int32),
        }

    fn.__name__ = f"run_kernel_{policy}_{mode}"
    return fn


class Design:
    """Rows of a simulation sweep: one (seed, belt speed, order, lambda) per example.

    Arrays are (n,). ``order_idx`` indexes :data:`deltasort_jax.model.scene.ORDERS`.
    """

    def __init__(self, seeds, speeds, order_idx, lams):
        arrays = [np.asarray(a) for a in (seeds, speeds, order_idx, lams)]
        n = max(a.size for a in arrays)
        self.seeds, self.speeds, self.order_idx, self.lams = (
            np.broadcast_to(a, (n,)).copy() for a in arrays
        )
        self.seeds = self.seeds.astype(np.int64)
        self.speeds = self.speeds.astype(np.float64)
        self.order_idx = self.order_idx.astype(np.int64)
        self.lams = self.lams.astype(np.float64)

    def __len__(self) -> int:
        return int(self.seeds.size)

    def key_arrays(self) -> dict[str, np.ndarray]:
        return {"seeds": self.seeds, "speeds": self.speeds, "order_idx": self.order_idx,
                "lams": self.lams}


# Seeds are 32-bit PRNG seeds with room for 2^24 examples: a sweep's layout seed is
# ``seed + i`` (a uint32), so every command takes seeds in [0, SEED_LIMIT).
SEED_LIMIT = 2**32 - 2**24


def check_seed(seed: int, name: str = "seed") -> int:
    """The one seed check of every command: an integer in [0, :data:`SEED_LIMIT`)."""
    if not (isinstance(seed, (int, np.integer)) and not isinstance(seed, bool) and 0 <= seed < SEED_LIMIT):
        raise ValueError(f"{name} must be an integer in [0, {SEED_LIMIT}), got {seed!r}")
    return int(seed)


def simulate_design(
    name: str,
    scene,
    policy: str,
    mode: str,
    n_beats: int,
    design: Design,
    *,
    chunk_size: int,
    dtype=np.float32,
    cache_dir: str | Path | None = None,
    progress: bool = False,
    devices: int | None = None,
    timings: list | None = None,
) -> dict[str, np.ndarray]:
    """Simulate every row of ``design`` with one static policy; resumable and sharded.

    Args:
        scene: :class:`deltasort_jax.model.scene.Scene` (everything but the batched fields).
        policy: ``fs``, ``greedy_nc`` or ``greedy``.
        mode: ``single`` (K independent beats per row) or ``continuous`` (one stream).
        n_beats: K, beats per row's layout (``stream=True`` in continuous mode).
        design: the rows.
    Returns:
        The outputs of :func:`run_kernel`, each with a leading axis ``len(design)``.
    """
    check_belt_speed(design.speeds, scene)
    params = make_params(scene, ORDERS[0], float(design.speeds[0]), dtype=dtype)
    slots = np.stack([scene.slots(o) for o in ORDERS]).astype(dtype)
    stream = mode == "continuous"
    fn = run_kernel(policy, mode)

    def make_batch(idx):
        layouts = beats_for_seeds(design.seeds[idx], scene, n_beats, stream, dtype)
        return (layouts, design.speeds[idx].astype(dtype), slots[design.order_idx[idx]],
                design.lams[idx].astype(dtype))

    config = {"scene": scene.to_dict(), "policy": policy, "mode": mode, "n_beats": n_beats,
              "dtype": np.dtype(dtype).name, "policy_source": policy_source_hash(policy)}
    return run_sweep(name, fn, make_batch, (params,), len(design), chunk_size=chunk_size,
                     devices=devices, config=config, key_arrays=design.key_arrays(),
                     cache_dir=cache_dir, progress=progress,
                     unit="beat" if mode == "single" else "run", timings=timings)
