"""The one batching layer: chunking, padding and sharding of per-example functions.

``batch_apply(fn, batched, shared)`` evaluates ``fn(*example, *shared)`` for every
example along the leading axis of ``batched``:

* ``jax.vmap`` over the examples of a chunk (or ``jax.lax.map``, one example at a
  time, for examples with large intermediates), ``jax.jit`` once per (fn, chunk
  width, device count, mode);
* chunk widths come from a fixed ladder (:func:`chunk_ladder`: the device count times
  1, 2, 4, ... up to the requested chunk size; or one fixed width), every chunk of a
  call has the same width and the last one is padded by repeating the last example:
  a batch of any size compiles one of a handful of programs, and batches of
  different sizes share them. Padding never changes a value (each example is
  computed on its own) and the padded outputs are dropped;
* the chunk's batch axis is sharded over a 1-D :class:`jax.sharding.Mesh` named
  ``"batch"`` of all requested devices of this process (CPU host devices on this
  machine, GPUs elsewhere); ``shared`` is replicated;
* in a run of several processes (:mod:`deltasort_jax.runtime.distributed`) every
  chunk is split over all processes' devices: the width is a multiple of the total
  device count, process ``p`` computes the ``p``-th of ``P`` equal slices on its own
  mesh, and the slices are gathered to every process
  (:func:`deltasort_jax.runtime.distributed.allgather`), so each process returns the
  whole result. The values are those of one process (each example is computed on
  its own; tested bit for bit);
* a Python loop over chunks bounds memory whatever the batch size; an optional
  callback sees each finished chunk (resumable writers) and an optional progress
  function the number of examples each chunk finished (progress bars).

:func:`concurrent_map` runs independent jobs (a study's configurations, each with
its own programs) in a few threads: XLA compiles a program on one core and releases
Python's lock while it compiles and while it runs, so one job's compilation overlaps
another's compilation or run. Results come back in the jobs' order and are those of
running the jobs one after the other (every job is computed on its own).

On a CPU the cores are exposed as host devices with ``deltasort --devices N`` (or
:func:`set_host_devices` before JAX initialises its backend).
"""

from __future__ import annotations

import os
import threading
from collections.abc import Callable, Iterable
from concurrent.futures import ThreadPoolExecutor
from contextlib import ExitStack
from typing import Any

import jax
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from . import distributed

_COMPILED: dict[Any, tuple[Callable, Mesh]] = {}
_COMPILED_LOCK = threading.Lock()
# XLA:CPU option of the fast-compile mode: LLVM's expensive passes are skipped. The
# single-beat program compiles in ~1.8 s instead of ~3 s with the same run time and
# the same values (measured on the 2-core CI machine)
_FAST_CPU_OPTIONS = {"xla_llvm_disable_expensive_passes": True}


def set_host_devices(n: int | None) -> None:
    """Expose ``n`` CPU host devices (must run before JAX's backend is initialised)."""
    if n is None:
        return
    if not (isinstance(n, int) and 1 <= n <= 256):
        raise ValueError(f"devices must be an integer in [1, 256], got {n}")
    try:
        jax.config.update("jax_num_cpu_devices", n)
    except Exception:  # older JAX: fall back to the XLA flag
        flags = os.environ.get("XLA_FLAGS", "")
        os.environ["XLA_FLAGS"] = f"{flags} --xla_force_host_platform_device_count={n}".strip()


def get_devices(devices: int | None = None) -> list:
    """The first ``devices`` JAX devices of this process (all of them by default; in a
    single-process run, all devices JAX sees)."""
    all_devices = jax.local_devices()
    if devices is None:
        return all_devices
    if not 1 <= devices <= len(all_devices):
        raise ValueError(f"devices must be in [1, {len(all_devices)}] (JAX sees {len(all_devices)})")
    return all_devices[:devices]


def compiler_options(fast_compile: bool) -> dict | None:
    """XLA compiler options of a compile mode (the backend must be initialised:
    call it when compiling, after the CLI has set the device count)."""
    return _FAST_CPU_OPTIONS if fast_compile and jax.default_backend() == "cpu" else None


def _shard_map(f: Callable, mesh: Mesh, in_specs, out_specs) -> Callable:
    """``jax.shard_map`` without its replication checks (JAX >= 0.6), or the experimental
    one of older JAX (``check_rep``), as ``pyproject.toml`` admits JAX 0.4.30 on."""
    if hasattr(jax, "shard_map"):
        try:
            return jax.shard_map(f, mesh=mesh, in_specs=in_specs, out_specs=out_specs, check_vma=False)
        except TypeError:  # a JAX whose shard_map still calls the check check_rep
            pass
    from jax.experimental.shard_map import shard_map  # older JAX

    return shard_map(f, mesh=mesh, in_specs=in_specs, out_specs=out_specs, check_rep=False)


def _compiled(fn: Callable, n_devices: int, fast_compile: bool, vectorize) -> tuple[Callable, Mesh]:
    key = (fn, n_devices, fast_compile, vectorize)
    with _COMPILED_LOCK:  # concurrent_map's threads: one jitted function per key
        if key in _COMPILED:
            return _COMPILED[key]
        mesh = Mesh(np.array(get_devices(n_devices)), ("batch",))
        batch_sharding = NamedSharding(mesh, PartitionSpec("batch"))
        replicated = NamedSharding(mesh, PartitionSpec())

        def run(batched, shared):
            if vectorize == "batched":
                # fn takes a whole slice: each device runs it on its own (no collectives)
                local = _shard_map(lambda b, s: fn(*b, *s), mesh, (PartitionSpec("batch"), PartitionSpec()),
                                   PartitionSpec("batch"))
                return local(batched, shared)
            if vectorize:
                return jax.vmap(lambda *ex: fn(*ex, *shared))(*batched)
            return jax.lax.map(lambda ex: fn(*ex, *shared), batched)

        jitted = jax.jit(run, in_shardings=(batch_sharding, replicated), out_shardings=batch_sharding,
                         compiler_options=compiler_options(fast_compile))
        _COMPILED[key] = (jitted, mesh)
        return _COMPILED[key]


def concurrent_workers() -> int:
    """Threads of :func:`concurrent_map`: ``DELTASORT_JOBS`` if set (an integer >= 1; 1
    runs the jobs one after the other), else 2 (one job compiles while another compiles
    or runs); always 1 in a run of several processes (their gathers must come in the
    same order in every process). The CLI calls it at start, so a bad value is an error
    before anything runs."""
    raw = os.environ.get("DELTASORT_JOBS", "2")
    n = int(raw) if raw.strip().isdigit() else 0
    if n < 1:
        raise ValueError(f"DELTASORT_JOBS must be an integer >= 1, got {raw!r}")
    return 1 if distributed.process_count() > 1 else n


def concurrent_map(fn: Callable, jobs: Iterable, *, workers: int | None = None,
                   on_result: Callable[[int, Any], None] | None = None) -> list:
    """``[fn(job) for job in jobs]``, computed by ``workers`` threads (default
    :func:`concurrent_workers`).

    Each job must be independent of the others (its own programs and inputs; JAX's
    compiled programs and ``batch_apply`` are safe to call from several threads), so the
    results are those of the loop. ``on_result(i, result)`` is called in this thread, in
    the jobs' order, as soon as jobs ``0..i`` have finished (e.g. to write the finished
    part of a study). The first exception (or Ctrl-C) is raised here once the running
    jobs end (the jobs not yet started are cancelled), so an interrupted study stops
    after at most one more job per thread.
    """
    jobs = list(jobs)
    workers = concurrent_workers() if workers is None else workers
    if not (isinstance(workers, int) and workers >= 1):
        raise ValueError(f"workers must be an integer >= 1, got {workers!r}")
    with ExitStack() as stack:
        if workers == 1 or len(jobs) <= 1:  # the loop itself, in this thread
            results = (fn(job) for job in jobs)
        else:
            pool = stack.enter_context(ThreadPoolExecutor(max_workers=min(workers, len(jobs)),
                                                          thread_name_prefix="deltasort"))
            futures = [pool.submit(fn, job) for job in jobs]
            stack.callback(lambda: [fut.cancel() for fut in futures])  # on an error: the jobs not started
            results = (fut.result() for fut in futures)
        out = []
        for i, result in enumerate(results):
            out.append(result)
            if on_result is not None:
                on_result(i, result)
    return out


def batch_size_of(batched) -> int:
    """The common leading size B of the arrays of ``batched`` (``ValueError`` if none or
    if they disagree)."""
    leaves = jax.tree_util.tree_leaves(batched)
    if not leaves:
        raise ValueError("batch_apply needs at least one batched array")
    sizes = {np.shape(x)[0] for x in leaves}
    if len(sizes) != 1:
        raise ValueError(f"batched arrays disagree on the batch size: {sorted(sizes)}")
    return sizes.pop()


def _round_up(n: int, multiple: int) -> int:
    return int(-(-n // multiple) * multiple)


def chunk_ladder(chunk_size: int, n_devices: int, min_chunk: int | None = None) -> tuple[int, ...]:
    """The chunk widths :func:`batch_apply` compiles for a requested ``chunk_size``.

    ``min_chunk * 2**k`` below the cap, then the cap; ``min_chunk`` (default: the
    device count) and the cap (``chunk_size``) are rounded up to multiples of the
    device count. E.g. ``(1, 2, 4, ..., 128, 256)`` for 256 on one device, ``(4, 8,
    16, 32)`` for 30 on four, ``(256,)`` for 256 with ``min_chunk=256``.
    """
    if chunk_size < 1:
        raise ValueError(f"chunk_size must be >= 1, got {chunk_size}")
    cap = _round_up(chunk_size, n_devices)
    width = min(cap, _round_up(n_devices if min_chunk is None else max(min_chunk, 1), n_devices))
    rungs = []
    while width < cap:
        rungs.append(width)
        width *= 2
    return (*rungs, cap)


def chunk_plan(total: int, chunk_size: int, n_devices: int, min_chunk: int | None = None) -> int:
    """Chunk width for ``total`` examples: the smallest rung of :func:`chunk_ladder`
    that holds them all, else the cap (then several chunks)."""
    ladder = chunk_ladder(chunk_size, n_devices, min_chunk)
    return next((w for w in ladder if w >= total), ladder[-1])


def programs_compiled(fn: Callable) -> int:
    """How many programs :func:`batch_apply` has compiled for ``fn`` (all chunk widths,
    device counts and compile modes): a batch of a new size that reuses a rung of the
    ladder adds none."""
    return sum(jitted._cache_size() for key, (jitted, _) in _COMPILED.items() if key[0] is fn)


def batch_apply(
    fn: Callable,
    batched: tuple,
    shared: tuple = (),
    chunk_size: int = 8192,
    devices: int | None = None,
    on_chunk: Callable[[int, int, Any], None] | None = None,
    start: int = 0,
    progress: Callable[[int], Any] | None = None,
    fast_compile: bool = False,
    min_chunk: int | None = None,
    vectorize: bool | str = True,
):
    """Evaluate ``fn(*example, *shared)`` over the leading axis of ``batched``.

    Args:
        fn: per-example pure function. Pass the same function object on every call
            (e.g. a module-level function or a ``functools.cache``d factory's result)
            so the compiled program is reused.
        batched: tuple of pytrees with a common leading batch axis B.
        shared: tuple of pytrees passed unbatched to every example (replicated).
        chunk_size: at most this many examples per chunk (memory bound); the width
            is a rung of :func:`chunk_ladder` (:func:`chunk_plan`).
        devices: number of devices of this process to shard over (default: all);
            in a multi-process run each process uses as many of its own.
        on_chunk: called as ``on_chunk(lo, hi, outputs_of_chunk)`` after each chunk.
        start: skip the examples before this index (resuming); their outputs are not
            returned.
        progress: called as ``progress(hi - lo)`` after each chunk (e.g. a tqdm bar's
            ``update``).
        fast_compile: skip XLA:CPU's expensive LLVM passes (:func:`compiler_options`):
            for programs compiled often and run briefly (the analyses); other
            backends ignore it.
        min_chunk: the ladder's smallest width (default: the device count). Pass
            ``chunk_size`` for one fixed width: one program whatever the batch size,
            for examples cheap enough that padding a small batch costs less than a
            compile; the default suits expensive examples (a GA run per beat).
        vectorize: ``jax.vmap`` over a chunk's examples; False: ``jax.lax.map``, one
            example after the other inside the compiled chunk (the memory of one
            example's intermediates, and the values of ``fn`` compiled unbatched --
            XLA can round a vectorised program differently in the last bit);
            ``"batched"``: ``fn`` is already vectorised -- it takes every batched array
            with its leading axis (each device's slice of the chunk, ``jax.shard_map``)
            and returns outputs with that axis (e.g.
            :func:`deltasort_jax.engine.simulate.simulate_beats`, item-major).
    Returns:
        The outputs as numpy arrays, batch axis B - start, or ``None`` if ``on_chunk``
        is given (outputs then go only to the callback, memory stays bounded) or no
        example is left.
    """
    if vectorize not in (True, False, "batched"):
        raise ValueError(f"vectorize must be True, False or 'batched', got {vectorize!r}")
    total = batch_size_of(batched)
    n_dev = len(get_devices(devices))
    n_proc, me = distributed.process_count(), distributed.process_index()
    chunk = chunk_plan(max(total - start, 1), chunk_size, n_dev * n_proc, min_chunk)
    width = chunk // n_proc  # this process's slice of every chunk (a multiple of n_dev)
    jitted, _ = _compiled(fn, n_dev, fast_compile, vectorize)
    outs = []
    for lo in range(start, total, chunk):
        hi = min(lo + chunk, total)
        idx = np.arange(lo, lo + chunk).clip(max=total - 1)  # pad by repeating the last example
        idx = idx[me * width:(me + 1) * width]
        part = jax.tree_util.tree_map(lambda x, idx=idx: np.asarray(x)[idx], batched)
        res = jax.tree_util.tree_map(np.asarray, jitted(part, shared))
        if n_proc > 1:
            res = distributed.allgather(res, f"a chunk of {getattr(fn, '__name__', 'a batch')}")
        res = jax.tree_util.tree_map(lambda y, n=hi - lo: y[:n], res)
        if on_chunk is not None:
            on_chunk(lo, hi, res)
        else:
            outs.append(res)
        if progress is not None:
            progress(hi - lo)
    if on_chunk is not None or not outs:
        return None
    return jax.tree_util.tree_map(lambda *xs: np.concatenate(xs, axis=0), *outs)
