"""``jax.random.uniform`` and ``jax.random.normal`` with the same values, bit for bit,
computed faster on a CPU (the camera's per-detection draws, ``engine/vision.py``).

Why. JAX's default PRNG is threefry 2x32 in its *partitionable* form: output word j is
``b1 ^ b2`` of one threefry hash of the counter j (``bits1 << 32 | bits2`` for 64-bit
words). On the CPU JAX lowers the hash's 20 rounds as a loop of 5 trips whose state
(two words per output element) is written to memory and read back on every trip; here
the rounds are written out, so XLA fuses the whole hash and the float conversion into
one pass (measured on 2 AMD EPYC cores, one core, 50 x 3000 x 5 draws: a uniform
6.4 -> 1.6 ms, a normal 7.7 -> 2.5 ms). A normal's ``erf_inv`` is kept out of fusions
with a hash or with the caller's selects (either makes it ~5-7x slower) by
:func:`draws`: the hashes, then the conversions, each computed in a one-trip loop whose
trip count XLA cannot see, a fusion boundary that XLA keeps (an optimisation barrier is
removed before fusion on the CPU). The whole camera (``vision.camera_frames``), 50 streams of 3,000 items,
one core: 42 -> 10 ms.

JAX's public API only: the values are pinned by the tests, not by sharing JAX's code.

What is reproduced (``jax/_src/random``, JAX 0.10): the key's two words; the counters
``0 .. size - 1`` (high word 0: at most 2^32 values per call); the 20 rounds with
their rotations and key schedule; the float conversion (the random mantissa bits
under an exponent of 1, minus 1, scaled to ``[minval, maxval)`` and clipped below);
the normal as ``sqrt(2) erf_inv(u)`` with ``u`` uniform in ``[nextafter(-1, 0), 1)``.
``tests/test_vision_filter.py`` checks every value against ``jax.random`` itself
(float32 and float64, raw and typed keys, vmapped), so a change in JAX shows there.
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax

_ROTATIONS = ((13, 15, 26, 6), (17, 29, 16, 24))
_PARITY = 0x1BD11BDA


def _rotate_left(x, d: int):
    return (x << np.uint32(d)) | (x >> np.uint32(32 - d))


def threefry2x32(k1, k2, x0, x1):
    """The threefry 2x32 hash (20 rounds), written out: ``(y0, y1)`` uint32 arrays."""
    ks = (k1, k2, k1 ^ k2 ^ np.uint32(_PARITY))
    x0 = x0 + ks[0]
    x1 = x1 + ks[1]
    for i in range(5):
        for r in _ROTATIONS[i % 2]:
            x0 = x0 + x1
            x1 = x0 ^ _rotate_left(x1, r)
        x0 = x0 + ks[(i + 1) % 3]
        x1 = x1 + ks[(i + 2) % 3] + np.uint32(i + 1)
    return x0, x1


def _key_words(key):
    data = jax.random.key_data(key) if jnp.issubdtype(key.dtype, jax.dtypes.prng_key) else key
    data = jnp.asarray(data, np.uint32)
    if data.shape != (2,):
        raise ValueError(f"key must be one threefry key (2 uint32 words), got shape {data.shape}")
    return data[0], data[1]


def random_bits(key, shape: tuple[int, ...], nbits: int = 32):
    """``jax.random.bits(key, shape)`` for 32- or 64-bit words (uint32 / uint64), the
    same values (partitionable threefry)."""
    size = int(np.prod(shape))
    if size >= 1 << 32:
        raise ValueError(f"at most 2^32 - 1 draws per call, got {size}")
    k1, k2 = _key_words(key)
    lo = lax.iota(np.uint32, size).reshape(shape)
    b1, b2 = threefry2x32(k1, k2, jnp.zeros(shape, np.uint32), lo)
    if nbits == 32:
        return b1 ^ b2
    if nbits == 64:
        return (b1.astype(np.uint64) << np.uint64(32)) | b2.astype(np.uint64)
    raise ValueError(f"nbits must be 32 or 64, got {nbits}")


def _floats(bits, dtype, minval, maxval):
    finfo = jnp.finfo(dtype)
    udt = bits.dtype
    mant = (bits >> np.array(finfo.bits - finfo.nmant, udt)) | np.array(1.0, dtype).view(udt)
    floats = lax.bitcast_convert_type(mant, dtype) - jnp.array(1.0, dtype)
    minval, maxval = jnp.asarray(minval, dtype), jnp.asarray(maxval, dtype)
    return lax.max(minval, floats * (maxval - minval) + minval)


def _check_dtype(dtype) -> Any:
    dtype = jnp.dtype(dtype)
    if dtype not in (jnp.float32, jnp.float64):
        raise ValueError(f"dtype must be float32 or float64, got {dtype}")
    return dtype


def _fenced(fn, trigger, shapes_dtypes):
    """``fn()`` computed in a loop of one trip whose trip count XLA cannot see (it
    depends on ``trigger``, a uint32 array): its outputs are a fusion boundary that
    XLA keeps (an optimisation barrier is removed before fusion on the CPU)."""
    one = (trigger >> np.uint32(31)) * np.uint32(0) + np.uint32(1)

    def body(c):
        return c[0] + np.uint32(1), fn()

    init = (np.uint32(0), tuple(jnp.zeros(shape, dt) for shape, dt in shapes_dtypes))
    return lax.while_loop(lambda c: c[0] < one, body, init)[1]


def draws(keys, kinds: tuple[str, ...], shape: tuple[int, ...], dtype: Any = jnp.float32) -> tuple:
    """One draw per key, ``kinds[i]`` "uniform" (``jax.random.uniform(keys[i], shape,
    dtype)``) or "normal" (``jax.random.normal(...)``), the same values.

    The hashes, then the conversions to floats (with the normals' ``erf_inv``), are
    each computed behind a fusion boundary (:func:`_fenced`), so that no ``erf_inv``
    shares a fusion with a hash or with the caller's selects (either makes it ~5x
    slower here: e.g. ``where(u < p, x + sigma n, nan)`` in ``vision.camera_frames``)."""
    dtype = _check_dtype(dtype)
    if len(keys) != len(kinds) or not set(kinds) <= {"uniform", "normal"}:
        raise ValueError(f"kinds must be 'uniform' or 'normal', one per key, got {kinds!r}")
    nbits = jnp.finfo(dtype).bits
    udt = np.uint32 if nbits == 32 else np.uint64
    trigger, _ = _key_words(keys[0])
    bits = _fenced(lambda: tuple(random_bits(k, shape, nbits) for k in keys), trigger, [(shape, udt)] * len(keys))
    lo = np.nextafter(np.array(-1.0, dtype), np.array(0.0, dtype), dtype=dtype)
    root2 = np.array(np.sqrt(2), dtype)

    def floats():
        return tuple(_floats(b, dtype, 0.0, 1.0) if kind == "uniform"
                     else lax.mul(root2, lax.erf_inv(_floats(b, dtype, lo, np.array(1.0, dtype))))
                     for b, kind in zip(bits, kinds, strict=True))

    return _fenced(floats, trigger, [(shape, dtype)] * len(keys))

