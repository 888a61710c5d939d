"""Batching, chunking and sharding of per-example functions.

``batch_apply(fn, batched, shared)`` evaluates ``fn(*example, *shared)`` for every
example along the leading axis of ``batched``:

* ``jax.vmap`` over the examples of a chunk, ``jax.jit`` once per (fn, chunk shape,
  device count) -- equal-size chunks (the last one padded) mean one compile;
* the chunk's batch axis is sharded over a 1-D :class:`jax.sharding.Mesh` named
  ``"batch"`` of all requested devices (CPU host devices on this machine, GPUs or a
  multi-host ``jax.distributed`` cluster elsewhere); ``shared`` is replicated;
* a Python loop over chunks bounds memory whatever the batch size, and an optional
  callback sees each finished chunk (progress bars, resumable writers).

On a CPU the cores are exposed as host devices with ``deltasort --devices N`` (or
:func:`set_host_devices` before JAX initialises its backend).
"""

from __future__ import annotations

import os
from collections.abc import Callable
from typing import Any

import jax
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

_COMPILED: dict[Any, Callable] = {}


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
    """The first ``devices`` JAX devices (all of them by default)."""
    all_devices = jax.devices()
    if devices is None:
        return all_devices
    if not 1 <= devices <= len(all_devices):
        raise ValueError(f"devices must be in [1, {len(all_devices)}] (JAX sees {len(all_devices)})")
    return all_devices[:devices]


def _compiled(fn: Callable, n_devices: int) -> tuple[Callable, Mesh]:
    key = (fn, n_devices)
    if key not in _COMPILED:
        mesh = Mesh(np.array(get_devices(n_devices)), ("batch",))
        batch_sharding = NamedSharding(mesh, PartitionSpec("batch"))
        replicated = NamedSharding(mesh, PartitionSpec())

        def run(batched, shared):
            return jax.vmap(lambda *ex: fn(*ex, *shared))(*batched)

        jitted = jax.jit(run, in_shardings=(batch_sharding, replicated), out_shardings=batch_sharding)
        _COMPILED[key] = (jitted, mesh)
    return _COMPILED[key]


def _to_host(y) -> np.ndarray:
    """A sharded output as one NumPy array on this host; on a multi-process mesh
    (``jax.distributed``) the shards of the other hosts are gathered first."""
    if jax.process_count() > 1 and not getattr(y, "is_fully_addressable", True):
        from jax.experimental import multihost_utils

        return np.asarray(multihost_utils.process_allgather(y, tiled=True))
    return np.asarray(y)


def batch_size_of(batched) -> int:
    leaves = jax.tree_util.tree_leaves(batched)
    if not leaves:
        raise ValueError("batch_apply needs at least one batched array")
    sizes = {np.shape(x)[0] for x in leaves}
    if len(sizes) != 1:
        raise ValueError(f"batched arrays disagree on the batch size: {sorted(sizes)}")
    return sizes.pop()


def chunk_plan(total: int, chunk_size: int, n_devices: int) -> int:
    """Chunk length: at most ``chunk_size``, a multiple of the device count."""
    if chunk_size < 1:
        raise ValueError(f"chunk_size must be >= 1, got {chunk_size}")
    chunk = min(chunk_size, total)
    return int(-(-chunk // n_devices) * n_devices)


def batch_apply(
    fn: Callable,
    batched: tuple,
    shared: tuple = (),
    chunk_size: int = 8192,
    devices: int | None = None,
    on_chunk: Callable[[int, int, Any], None] | None = None,
    start: int = 0,
):
    """Evaluate ``fn(*example, *shared)`` over the leading axis of ``batched``.

    Args:
        fn: per-example pure function. Pass the same function object on every call
            (e.g. a module-level function or a cached ``functools.partial``) so the
            compiled program is reused.
        batched: tuple of pytrees with a common leading batch axis B.
        shared: tuple of pytrees passed unbatched to every example (replicated).
        chunk_size: examples per chunk (memory bound).
        devices: number of devices to shard over (default: all).
        on_chunk: called as ``on_chunk(lo, hi, outputs_of_chunk)`` after each chunk.
        start: skip the examples before this index (resuming); their outputs are not
            returned.
    Returns:
        The outputs as numpy arrays, batch axis B - start, or ``None`` if ``on_chunk``
        is given (outputs then go only to the callback, memory stays bounded).
    """
    total = batch_size_of(batched)
    n_dev = len(get_devices(devices))
    chunk = chunk_plan(max(total - start, 1), chunk_size, n_dev)
    jitted, _ = _compiled(fn, n_dev)
    outs = []
    for lo in range(start, total, chunk):
        hi = min(lo + chunk, total)
        idx = np.arange(lo, lo + chunk).clip(max=total - 1)  # pad by repeating the last example
        part = jax.tree_util.tree_map(lambda x, idx=idx: np.asarray(x)[idx], batched)
        res = jax.tree_util.tree_map(lambda y, n=hi - lo: _to_host(y)[:n], jitted(part, shared))
        if on_chunk is not None:
            on_chunk(lo, hi, res)
        else:
            outs.append(res)
    if on_chunk is not None:
        return None
    if not outs:
        return None
    return jax.tree_util.tree_map(lambda *xs: np.concatenate(xs, axis=0), *outs)
