"""Item streams: what comes down the belt (``docs/model.md#item-streams``).

A stream generator is a pure function of a key and static sizes that returns the
engine's layout, (K, N, 2) item positions at t = 0 of the run's clock, items sorted
by x within a beat and beat k upstream of beat k - 1: the engine fills one box of
N = ``items_per_beat`` slots from each beat's items. Every generator draws exactly
K N items, so its layout has static shape; the belt length they cover follows
from the stream's density or rate.

Kinds (:data:`STREAM_KINDS`):

* ``paper`` -- the paper's beat convention, the default, bit for bit
  :func:`deltasort_jax.model.layouts.random_beats`: every beat's N items uniform in
  its own ``L_beat = N / density`` of belt (stratified: exactly N per beat).
* ``uniform`` -- a density in items per metre of belt (``density_per_m``, default
  the scene's), the K N items uniform over the whole stream's length K N / density
  (not stratified: a beat's box takes the next N items, wherever they are).
* ``poisson`` -- arrivals at ``rate_per_s`` items/s at the belt speed: gaps along the
  belt are exponential with mean v / rate mm (continuous mode only: a Poisson
  process has no beat of its own).
* ``clustered`` -- bunches of ``cluster_size`` items, Gaussian with standard
  deviation ``cluster_spread_mm`` in x and y around centres uniform along the
  stream (mirrored back into the item band and the stream's extent), to stress
  the planners.

Every kind can draw items **non-overlapping** (``non_overlapping``: minimum
centre distance ``item_diameter_mm``) by vectorised rejection: all items are
drawn, every item that overlaps an item of lower index (or an already accepted
one) is redrawn, in rounds, until none overlaps (:func:`separate`). The rounds
are a ``lax.while_loop`` over the whole batch; the acceptance rate of the first
round is returned by :func:`draw_stream_stats` (documented in the README).

A continuous stream (``stream=True``) starts at ``x_max - L`` with ``L`` its first beat's
length (``N / density``; the paper's ``L_beat``); a sparse stream whose ``L`` is longer than
the workspace (e.g. a Poisson stream of one item per second at 150 mm/s) starts at the
workspace's middle instead, which would otherwise put items past ``x_min`` at t = 0, lost
before the run starts.

Single beats (``stream=False``) are independent scenes, each inside the
workspace at t = 0: beat items in ``[x_max - L, x_max]`` with
``L = N / density`` (``paper``, ``uniform``, ``clustered``).
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from ..model.layouts import random_beats
from ..model.scene import Scene

STREAM_KINDS = ("paper", "uniform", "poisson", "clustered")
# The largest packing fraction (pi d^2 / 4 per item over the item band's area per item)
# a non-overlapping stream may ask for: random sequential adsorption of discs jams at
# about 0.547 in 2-D; below 0.45 the rejection rounds converge in a few rounds.
MAX_PACKING = 0.45
MAX_SEPARATION_ROUNDS = 1000
# neighbours (in x order) each item is checked against for overlaps; the draw checks
# that no item has more than this many others within one diameter in x
_WINDOW = 32


@dataclasses.dataclass(frozen=True)
class StreamSpec:
    """What comes down the belt (static: part of the jit key, all plain numbers).

    Fields:
        kind: one of :data:`STREAM_KINDS`.
        density_per_m: items per metre of belt for ``uniform`` / ``clustered``
            (None: the scene's ``item_density_per_m``).
        rate_per_s: arrivals per second for ``poisson`` (required there).
        cluster_size: items per bunch for ``clustered``.
        cluster_spread_mm: standard deviation of a bunch around its centre, mm.
        non_overlapping: draw items at least ``item_diameter_mm`` apart.
    """

    kind: str = "paper"
    density_per_m: float | None = None
    rate_per_s: float | None = None
    cluster_size: int = 6
    cluster_spread_mm: float = 20.0
    non_overlapping: bool = False

    def label(self) -> str:
        """A short name for tables and file names, e.g. ``poisson(rate=5)``."""
        parts = []
        if self.kind in ("uniform", "clustered") and self.density_per_m is not None:
            parts.append(f"density={self.density_per_m:g}")
        if self.kind == "poisson":
            parts.append(f"rate={self.rate_per_s:g}")
        if self.kind == "clustered":
            parts.append(f"size={self.cluster_size},spread={self.cluster_spread_mm:g}")
        if self.non_overlapping:
            parts.append("non_overlapping")
        return self.kind + (f"({','.join(parts)})" if parts else "")


class StreamStats(NamedTuple):
    """Diagnostics of a draw (per stream).

    Fields:
        acceptance: () fraction of the first round's items that did not overlap
            (1 without ``non_overlapping``).
        rounds: () int32 rejection rounds used.
        overlaps: () int32 overlapping pairs left (0 unless the rounds ran out).
        crowded: () bool, some item had more than the checked number of neighbours
            within one diameter in x (the overlap test would have been incomplete).
    """

    acceptance: Any
    rounds: Any
    overlaps: Any
    crowded: Any


def density_of(spec: StreamSpec, scene: Scene, speed: float | None = None) -> float:
    """Items per metre of belt the stream carries on average."""
    if spec.kind == "poisson":
        v = scene.belt_speed_mm_s if speed is None else speed
        return spec.rate_per_s / (v / 1000.0)
    return scene.item_density_per_m if spec.density_per_m is None else spec.density_per_m


def guaranteed_spacing_mm(spec: StreamSpec, scene: Scene) -> float:
    """Smallest centre distance the stream guarantees (0 unless non-overlapping)."""
    return scene.item_diameter_mm if spec.non_overlapping else 0.0


def check_stream(spec: StreamSpec, scene: Scene, mode: str, speed: float | None = None) -> StreamSpec:
    """Validate a stream for a scene and mode before any tracing.

    Raises ``ValueError`` naming the option (``--stream``, ``--density``, ``--rate``,
    ``--cluster-size``, ``--cluster-spread-mm``, ``--non-overlapping``) and its range.
    """
    if spec.kind not in STREAM_KINDS:
        raise ValueError(f"--stream must be one of {STREAM_KINDS}, got {spec.kind!r}")
    if spec.density_per_m is not None:
        if spec.kind not in ("uniform", "clustered"):
            raise ValueError(f"--density applies to --stream uniform or clustered, not {spec.kind}")
        if not (math.isfinite(spec.density_per_m) and 0 < spec.density_per_m <= 1e6):
            raise ValueError(f"--density must be in (0, 1e6] items/m, got {spec.density_per_m}")
    if spec.kind == "poisson":
        if spec.rate_per_s is None:
            raise ValueError("--stream poisson needs --rate (arrivals per second, > 0)")
        if not (math.isfinite(spec.rate_per_s) and 0 < spec.rate_per_s <= 1e6):
            raise ValueError(f"--rate must be in (0, 1e6] items/s, got {spec.rate_per_s}")
        if mode != "continuous":
            raise ValueError("--stream poisson needs --mode continuous (arrivals have no beat of their own)")
        v = scene.belt_speed_mm_s if speed is None else speed
        if not v > 0:
            raise ValueError("--stream poisson needs a belt speed > 0 (arrivals are carried by the belt)")
    elif spec.rate_per_s is not None:
        raise ValueError(f"--rate applies to --stream poisson, not {spec.kind}")
    if spec.kind == "clustered":
        if not (isinstance(spec.cluster_size, int) and 1 <= spec.cluster_size <= 10_000):
            raise ValueError(f"--cluster-size must be an integer in [1, 10000], got {spec.cluster_size}")
        if not (math.isfinite(spec.cluster_spread_mm) and 0 <= spec.cluster_spread_mm <= 1e4):
            raise ValueError(f"--cluster-spread-mm must be in [0, 10000] mm, got {spec.cluster_spread_mm}")
    n = scene.items_per_beat
    density = density_of(spec, scene, speed)
    length = n / (density / 1000.0)
    if mode == "single" and length > scene.x_max_mm - scene.x_min_mm:
        raise ValueError(
            f"--density must be >= {1000.0 * n / (scene.x_max_mm - scene.x_min_mm):g} items/m in single "
            f"mode: a beat's {n} items must fit in the workspace length {scene.x_max_mm - scene.x_min_mm} mm"
        )
    if spec.non_overlapping:
        band = scene.belt_y_max_mm - scene.belt_y_min_mm
        packing = (density / 1000.0) / band * math.pi * scene.item_diameter_mm**2 / 4.0
        if packing > MAX_PACKING:
            d_max = 1000.0 * MAX_PACKING * band / (math.pi * scene.item_diameter_mm**2 / 4.0)
            raise ValueError(
                f"--non-overlapping: items of item_diameter_mm = {scene.item_diameter_mm} at {density:g} "
                f"items/m on a {band:g} mm item band cover {packing:.2f} of it; at most {MAX_PACKING} fits "
                f"random non-overlapping placement (density <= {d_max:.4g} items/m, or smaller items)"
            )
    return spec


def draw_stream(key, scene: Scene, n_beats: int, spec: StreamSpec | None = None, stream: bool = False,
                dtype=None, speed=None):
    """Draw one layout of ``n_beats`` beats of ``items_per_beat`` items.

    Args:
        key: a ``jax.random`` key.
        scene: the scene (item band, workspace, density, item diameter).
        n_beats: K (static).
        spec: the :class:`StreamSpec` (static; default ``paper``).
        stream: False -- independent single beats; True -- one continuous stream.
        dtype: float dtype (default float64 under x64, else float32).
        speed: belt speed for ``poisson`` (mm/s, a Python number: it sets the gaps;
            default the scene's).
    Returns:
        (K, N, 2) positions at t = 0, x ascending within a beat.
    """
    return draw_stream_stats(key, scene, n_beats, spec, stream, dtype, speed)[0]


def draw_stream_stats(key, scene: Scene, n_beats: int, spec: StreamSpec | None = None, stream: bool = False,
                      dtype=None, speed=None):
    """:func:`draw_stream` and its :class:`StreamStats`."""
    spec = StreamSpec() if spec is None else spec
    if dtype is None:
        dtype = jnp.float64 if jax.config.jax_enable_x64 else jnp.float32
    n = scene.items_per_beat
    ones = StreamStats(acceptance=jnp.ones((), jnp.float32), rounds=jnp.zeros((), jnp.int32),
                       overlaps=jnp.zeros((), jnp.int32), crowded=jnp.zeros((), bool))
    if spec.kind == "paper" and not spec.non_overlapping:
        return random_beats(key, scene, n_beats, stream, dtype), ones
    density = density_of(spec, scene, speed)
    beat_len = n / (density / 1000.0)
    x_lo = scene.x_max_mm - (scene.beat_length_mm if spec.kind == "paper" else beat_len)
    if stream:  # a sparse stream whose first beat would start past x_min starts mid-workspace
        x_lo = jnp.where(x_lo <= scene.x_min_mm, scene.x_min_mm + 0.5 * (scene.x_max_mm - scene.x_min_mm), x_lo)
    y_lo, y_hi = scene.belt_y_min_mm, scene.belt_y_max_mm
    k_draw, k_sep = jax.random.split(key)
    if stream:
        total = n_beats * n
        extent = (n_beats * scene.beat_length_mm) if spec.kind == "paper" else total / (density / 1000.0)
        x, y = _draw(k_draw, spec, scene, total, x_lo, extent, y_lo, y_hi, speed)
        regions = None
        if spec.kind == "paper":
            regions = (x_lo + scene.beat_length_mm * jnp.repeat(jnp.arange(n_beats), n), scene.beat_length_mm)
        stats = ones
        if spec.non_overlapping:
            x, y, stats = separate(k_sep, x, y, scene.item_diameter_mm, _redraw(spec, scene, x_lo, extent,
                                                                                   y_lo, y_hi, regions))
        order = jnp.argsort(x)
        x, y = x[order], y[order]
        xy = jnp.stack([x, y], axis=-1).reshape(n_beats, n, 2)
        return xy.astype(dtype), stats

    def one(k):
        kd, ks = jax.random.split(k)
        x, y = _draw(kd, spec, scene, n, x_lo, beat_len if spec.kind != "paper" else scene.beat_length_mm,
                     y_lo, y_hi, speed)
        stats = ones
        if spec.non_overlapping:
            length = beat_len if spec.kind != "paper" else scene.beat_length_mm
            x, y, stats = separate(ks, x, y, scene.item_diameter_mm,
                                   _redraw(spec, scene, x_lo, length, y_lo, y_hi, None))
        order = jnp.argsort(x)
        return jnp.stack([x[order], y[order]], axis=-1), stats

    keys = jax.vmap(lambda i: jax.random.fold_in(k_draw, i))(jnp.arange(n_beats))
    xy, stats = jax.vmap(one)(keys)
    agg = StreamStats(acceptance=jnp.mean(stats.acceptance), rounds=jnp.max(stats.rounds),
                      overlaps=jnp.sum(stats.overlaps), crowded=jnp.any(stats.crowded))
    return xy.astype(dtype), agg


def _mirror(v, lo, hi):
    """Fold values into [lo, hi] by reflection at the ends (period 2 (hi - lo))."""
    w = hi - lo
    u = jnp.mod(v - lo, 2.0 * w)
    return lo + jnp.where(u > w, 2.0 * w - u, u)


def _draw(key, spec: StreamSpec, scene: Scene, total: int, x_lo: float, extent: float, y_lo: float,
          y_hi: float, speed):
    """``total`` items of the stream, unsorted, float32: (total,) x and y."""
    kx, ky, kc = jax.random.split(key, 3)
    uy = jax.random.uniform(ky, (total,), jnp.float32)
    y = y_lo + (y_hi - y_lo) * uy
    if spec.kind == "paper":
        # stratified: item i in the band of beat i // N (as random_beats)
        n = scene.items_per_beat
        ux = jax.random.uniform(kx, (total,), jnp.float32)
        x = x_lo + scene.beat_length_mm * (jnp.arange(total) // n).astype(jnp.float32) + scene.beat_length_mm * ux
    elif spec.kind == "uniform":
        x = x_lo + extent * jax.random.uniform(kx, (total,), jnp.float32)
    elif spec.kind == "poisson":
        v = scene.belt_speed_mm_s if speed is None else speed
        gaps = jax.random.exponential(kx, (total,), jnp.float32) * (v / spec.rate_per_s)
        x = x_lo + jnp.cumsum(gaps)
    else:  # clustered
        m = -(-total // spec.cluster_size)
        centres = x_lo + extent * jax.random.uniform(kc, (m,), jnp.float32)
        cy = y_lo + (y_hi - y_lo) * jax.random.uniform(jax.random.fold_in(kc, 1), (m,), jnp.float32)
        which = jnp.arange(total) // spec.cluster_size
        dx, dy = spec.cluster_spread_mm * jax.random.normal(kx, (2, total), jnp.float32)
        x = _mirror(centres[which] + dx, x_lo, x_lo + extent)
        y = _mirror(cy[which] + dy, y_lo, y_hi)
    return x, y


def _redraw(spec: StreamSpec, scene: Scene, x_lo, extent, y_lo, y_hi, regions):
    """A function ``(key, x, y) -> (x, y)`` drawing fresh positions for redrawn items:
    uniform over the stream's extent (or, for ``paper`` streams, each item's own beat
    band ``regions = (band_start (n,), band_length)``), and, for ``poisson`` and
    ``clustered``, uniform within one diameter's ring of the rejected position's
    neighbourhood -- the stream keeps its shape, the overlap goes."""
    d = scene.item_diameter_mm

    def redraw(key, x, y):
        ka, kb = jax.random.split(key)
        uy = jax.random.uniform(kb, x.shape, jnp.float32)
        ny = y_lo + (y_hi - y_lo) * uy
        ux = jax.random.uniform(ka, x.shape, jnp.float32)
        if spec.kind == "paper":
            start, length = regions if regions is not None else (x_lo, extent)
            nx = start + length * ux
        elif spec.kind == "uniform":
            nx = x_lo + extent * ux
        elif spec.kind == "clustered":  # keep the bunches: move the item by up to spread + 2 d
            r = spec.cluster_spread_mm + 2.0 * d
            nx = _mirror(x + r * (2.0 * ux - 1.0), x_lo, x_lo + extent)
            ny = _mirror(y + r * (2.0 * uy - 1.0), y_lo, y_hi)
        else:  # poisson: keep the arrival structure (reflected at the stream's start only)
            nx = x + 2.0 * d * (2.0 * ux - 1.0)
            nx = jnp.where(nx < x_lo, 2.0 * x_lo - nx, nx)
        return nx, ny

    return redraw


def overlaps_of(x, y, d: float, settled=None, window: int = _WINDOW):
    """Which items must be redrawn: those not ``settled`` that overlap (centre distance
    < d) a settled item or an unsettled item of lower index; and is the test complete
    (no item with more than ``window`` neighbours within d in x)? Items are compared
    with their ``window`` neighbours on each side in x order.

    Args:
        x, y: (n,) positions, mm.
        d: minimum centre distance, mm.
        settled: (n,) bool items already placed for good (default none).
    Returns:
        (n,) bool must-redraw, () int32 overlapping pairs (each counted from both
        sides), () bool crowded.
    """
    n = x.shape[0]
    settled = jnp.zeros((n,), bool) if settled is None else settled
    w = min(window, n - 1)
    if w <= 0:
        return jnp.zeros((n,), bool), jnp.zeros((), jnp.int32), jnp.zeros((), bool)
    order = jnp.argsort(x)
    xs, ys, idx, st = x[order], y[order], order, settled[order]
    offs = jnp.arange(1, w + 1)
    pos = jnp.arange(n)[:, None]
    nb = jnp.concatenate([pos - offs[None, :], pos + offs[None, :]], axis=1)  # (n, 2w)
    ok = (nb >= 0) & (nb < n)
    nbc = jnp.clip(nb, 0, n - 1)
    dist2 = (xs[nbc] - xs[:, None]) ** 2 + (ys[nbc] - ys[:, None]) ** 2
    hit = ok & (dist2 < d * d)
    conflict = hit & (st[nbc] | (idx[nbc] < idx[:, None])) & ~st[:, None]
    redraw = jnp.zeros((n,), bool).at[idx].set(jnp.any(conflict, axis=1))
    # crowded: the w-th neighbour on either side still within d in x
    far_lo = jnp.where(jnp.arange(n) - w >= 0, xs[jnp.clip(jnp.arange(n) - w, 0, n - 1)], -jnp.inf)
    far_hi = jnp.where(jnp.arange(n) + w < n, xs[jnp.clip(jnp.arange(n) + w, 0, n - 1)], jnp.inf)
    crowded = jnp.any((xs - far_lo < d) | (far_hi - xs < d))
    return redraw, jnp.sum(hit).astype(jnp.int32), crowded


def separate(key, x, y, d: float, redraw, max_rounds: int = MAX_SEPARATION_ROUNDS):
    """Redraw overlapping items until no two are closer than ``d`` (vectorised rejection).

    Round r: every item that is not settled and overlaps a settled item or an unsettled
    item of lower index is redrawn with ``redraw(fold_in(key, r), x, y)``; every other
    item is settled for good (it overlaps nothing settled, and the items it might
    overlap are the ones redrawn). So settled items never move, the lowest-index
    unsettled item settles unless it hits a settled one, and each redrawn item settles
    with the first round's acceptance probability or better: the rounds end after a
    few times ``log(n) / -log(1 - acceptance)``. ``lax.while_loop``; no Python loop
    over items.

    Returns:
        x, y (n,) and :class:`StreamStats`.
    """
    if d <= 0:
        return x, y, StreamStats(jnp.ones((), jnp.float32), jnp.zeros((), jnp.int32),
                                 jnp.zeros((), jnp.int32), jnp.zeros((), bool))
    bad0, _, crowded0 = overlaps_of(x, y, d)
    acceptance = 1.0 - jnp.mean(bad0.astype(jnp.float32))

    def cond(state):
        _, _, bad, _, r, _ = state
        return jnp.any(bad) & (r < max_rounds)

    def body(state):
        x, y, bad, settled, r, crowded = state
        settled = settled | ~bad
        nx, ny = redraw(jax.random.fold_in(key, r), x, y)
        x = jnp.where(bad, nx, x)
        y = jnp.where(bad, ny, y)
        bad, _, c = overlaps_of(x, y, d, settled)
        return x, y, bad, settled, r + 1, crowded | c

    init = (x, y, bad0, jnp.zeros(x.shape, bool), jnp.zeros((), jnp.int32), crowded0)
    x, y, bad, _, rounds, crowded = jax.lax.while_loop(cond, body, init)
    _, pairs, _ = overlaps_of(x, y, d)
    return x, y, StreamStats(acceptance=acceptance, rounds=rounds, overlaps=pairs // 2, crowded=crowded)


def stream_layouts(key, scene: Scene, n_layouts: int, n_beats: int, spec: StreamSpec, stream: bool,
                   dtype=None, speed=None):
    """(n_layouts, K, N, 2): one independent stream per ``fold_in(key, i)``; the same as
    :func:`deltasort_jax.model.layouts.random_layouts` for the ``paper`` stream."""
    keys = jax.vmap(lambda i: jax.random.fold_in(key, i))(jnp.arange(n_layouts))
    return jax.vmap(lambda k: draw_stream(k, scene, n_beats, spec, stream, dtype, speed))(keys)


def check_drawn(stats: StreamStats, spec: StreamSpec) -> None:
    """Raise if a non-overlapping draw did not separate every item (after the draw,
    in NumPy): the rounds ran out, or some item had too many close neighbours."""
    if not spec.non_overlapping:
        return
    if bool(np.any(np.asarray(stats.crowded))) or int(np.sum(np.asarray(stats.overlaps))) > 0:
        raise ValueError(
            "--non-overlapping: the stream could not be drawn without overlaps (too dense for random "
            "placement); lower --density / --rate or item_diameter_mm"
        )
