"""Permutation operators of the GA: on one individual (``vmap`` them at the call site),
and row-batched forms on (P, N) populations that the planner uses (:func:`pmx_rows`,
:func:`inversion_rows`, :func:`inverse_rows`, the gather :func:`take_rows`; tested
equal to the vmapped ones). Every index they gather or scatter with is a gene, a rank
or a position of a permutation, so in bounds (the gathers promise it to XLA): the
rows must be permutations of ``0 .. N - 1``.

An individual is a permutation ``perm`` (N,) of a beat's items: ``perm[r]`` is the
item picked at rank ``r``. The paper does not name its operators (``docs/model.md#open-parameters``); these are the textbook ones: tournament selection, order
crossover (OX1, Davis), partially mapped crossover (PMX, Goldberg & Lingle), swap and
inversion mutation. :mod:`deltasort_jax.baselines.ga_reference` has NumPy twins
(the tests check they agree).
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp


def ranks_of(perm):
    """rank[perm[r]] = r: the ``priority`` array of the ``order`` policy. (N,) int32."""
    n = perm.shape[-1]
    return jnp.zeros(n, jnp.int32).at[perm].set(jnp.arange(n, dtype=jnp.int32))


def _ordered(a, b):
    return jnp.minimum(a, b), jnp.maximum(a, b)


def ox1(p1, p2, a, b):
    """Order crossover (OX1, Davis 1985).

    The child keeps ``p1[a..b]`` in place; the other positions, from ``b + 1`` on
    (wrapping), take the genes of ``p2`` read from ``b + 1`` on (wrapping) that are not
    in the kept segment, in that order.

    Args:
        p1, p2: (N,) permutations.
        a, b: () cut points in [0, N), either order (the segment is [min, max]).
    Returns:
        (N,) permutation.
    """
    n = p1.shape[0]
    a, b = _ordered(a, b)
    pos = jnp.arange(n)
    in_seg = (pos >= a) & (pos <= b)
    gene_kept = jnp.zeros(n, bool).at[p1].set(in_seg)
    order = (b + 1 + pos) % n  # positions from b + 1, wrapping
    p2r = p2[order]
    take = ~gene_kept[p2r]
    slot = jnp.cumsum(take) - 1  # rank among the genes taken from p2
    taken = jnp.zeros(n, p1.dtype).at[jnp.where(take, slot, n)].set(p2r, mode="drop")
    # the first N - L positions of `order` are exactly those outside [a, b]
    vals = jnp.where(pos < n - (b - a + 1), taken, p1[order])
    return jnp.zeros(n, p1.dtype).at[order].set(vals)


def pmx(p1, p2, a, b):
    """Partially mapped crossover (PMX, Goldberg & Lingle 1985).

    The child keeps ``p1[a..b]``; every other position ``i`` takes ``g = p2[i]``,
    mapped through the segment while it collides (``g <- p2[pos_in_p1(g)]`` while
    ``g`` is in ``p1[a..b]``). The chains are followed by pointer doubling.

    Args / Returns: as :func:`ox1`.
    """
    n = p1.shape[0]
    a, b = _ordered(a, b)
    pos = jnp.arange(n)
    in_seg = (pos >= a) & (pos <= b)
    pos1 = ranks_of(p1)  # position of each gene in p1
    step = jnp.where(in_seg[pos1], p2[pos1], pos).astype(p1.dtype)  # one mapping step; fixed outside
    for _ in range(max(1, math.ceil(math.log2(n)))):  # step^(2^k): chains are shorter than N
        step = step[step]
    return jnp.where(in_seg, p1, step[p2]).astype(p1.dtype)


def take_rows(arr, idx):
    """``arr[c, idx[c, k]]`` for every row c (indices in range by construction): a
    ``take_along_axis`` that promises in-bounds indices, which XLA:CPU runs about 2.8x
    faster than a clamped flat gather (0.46 vs 1.3 ns per element, measured)."""
    return jnp.take_along_axis(arr, idx, axis=-1, mode="promise_in_bounds")


def inverse_rows(perms):
    """:func:`ranks_of` of every row of ``perms`` (C, N): one flat scatter of the C N
    positions (unique, in-bounds indices), about 2x faster than C row scatters."""
    c, n = perms.shape
    off = (jnp.arange(c, dtype=perms.dtype) * n)[:, None]
    pos = jnp.tile(jnp.arange(n, dtype=perms.dtype), c)
    flat = jnp.zeros(c * n, perms.dtype).at[(perms + off).reshape(-1)].set(pos, unique_indices=True,
                                                                           mode="promise_in_bounds")
    return flat.reshape(c, n)


def pmx_rows(p1, p2, a, b, pos1=None):
    """:func:`pmx` of C pairs at once: ``p1``, ``p2`` (C, N), cut points ``a``, ``b`` (C,);
    the same children (tested), followed in position space.

    With ``sigma(k) = pos1[p2[k]]`` (where p1 holds the gene that p2 holds at ``k``),
    :func:`pmx`'s chain from an outside position ``i`` (``g <- p2[pos1[g]]`` while ``g``
    lies in p1's segment) visits the positions ``i, sigma(i), sigma^2(i), ...`` while
    ``sigma`` lands in ``[a, b]``, and the child takes ``p2`` at the last of them. So
    ``tau(k) = sigma(k)`` if that is in the segment, else ``k``; its fixed point is
    reached by pointer doubling (chains visit distinct segment positions: fewer than
    N steps), and the child is ``p1`` in the segment, ``p2[tau^inf]`` outside.

    Args:
        p1, p2: (C, N) permutations.
        a, b: (C,) cut points in [0, N), either order.
        pos1: (C, N) ``ranks_of`` of each row of ``p1`` if the caller has them (the
            GA carries its population's ranks), else computed (:func:`inverse_rows`).
    Returns:
        (C, N) children.
    """
    c, n = p1.shape
    a, b = _ordered(a, b)
    lo, hi = a[:, None].astype(p1.dtype), b[:, None].astype(p1.dtype)
    pos = jnp.arange(n, dtype=p1.dtype)
    if pos1 is None:
        pos1 = inverse_rows(p1)
    sigma = take_rows(pos1.astype(p1.dtype), p2)
    tau = jnp.where((sigma >= lo) & (sigma <= hi), sigma, pos)
    for _ in range(max(1, math.ceil(math.log2(n)))):  # tau^(2^k): chains are shorter than N
        tau = take_rows(tau, tau)
    return jnp.where((pos >= lo) & (pos <= hi), p1, take_rows(p2, tau))


def inversion_rows(perms, a, b):
    """:func:`inversion_mutation` of every row: ``perms`` (C, N), ``a``, ``b`` (C,)."""
    a, b = _ordered(a, b)
    lo, hi = a[:, None], b[:, None]
    pos = jnp.arange(perms.shape[1], dtype=lo.dtype)
    return take_rows(perms, jnp.where((pos >= lo) & (pos <= hi), lo + hi - pos, pos).astype(perms.dtype))


def swap_mutation(perm, i, j):
    """Swap the genes at positions ``i`` and ``j`` (a no-op if equal)."""
    return perm.at[i].set(perm[j]).at[j].set(perm[i])


def inversion_mutation(perm, a, b):
    """Reverse the segment ``perm[min(a,b) .. max(a,b)]``."""
    a, b = _ordered(a, b)
    pos = jnp.arange(perm.shape[0])
    return perm[jnp.where((pos >= a) & (pos <= b), a + b - pos, pos)]


def tournament(draws, fitness):
    """Tournament selection: the fittest of each group of drawn individuals.

    Args:
        draws: (..., T) int population indices, one group of T draws per tournament
            (drawn with replacement by the caller).
        fitness: (P,) fitness of the population (lower is fitter).
    Returns:
        (...) int the winner of each tournament (the first drawn among equals).
    """
    return jnp.take_along_axis(draws, jnp.argmin(fitness[draws], axis=-1)[..., None], axis=-1)[..., 0]


CROSSOVER_FNS = {"ox1": ox1, "pmx": pmx}
# the row-batched forms ask() uses (the same children as vmap of CROSSOVER_FNS, tested);
# they take the first parents' ranks as ``pos1`` (only PMX uses them)
CROSSOVER_ROWS = {"ox1": lambda p1, p2, a, b, pos1=None: jax.vmap(ox1)(p1, p2, a, b), "pmx": pmx_rows}
