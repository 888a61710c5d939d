"""The planner interface: a :class:`Planner` plans a whole beat, the engine replays it.

A policy picks one item at each slot from the step's view; a planner looks at the
whole beat at its start and returns a pick order, as ``priority`` ranks that the
engine's ``order`` policy replays (the first item of the plan still available is
picked at each slot, with the belt moving, interception and lost items: the engine's
physics, not the planner's, gives the reported beat time). A registered planner is
used like a policy: by name in :func:`plan_run` (and on the command line).

The interface of ``planner.plan_beat``, pure and traceable (``vmap`` / ``jit``)::

    plan_beat(key, items_xy, params, static, planner_params, *, t0, robot_xy, wait) -> Plan

* ``key``: PRNG key of the beat; ``items_xy`` (N, 2) the beat's items at t = 0 of the
  run's clock, mm; ``params`` the traced :class:`deltasort_jax.model.scene.Params`.
* ``static = planner.static_of(config)``: the hashable part of the planner's config
  (sizes, kinds: the ``jit`` key); it has at least ``beat_batch`` (beats planned at
  once in single mode) and ``unroll`` (``lax.scan`` unroll of the replay).
* ``planner_params = planner.params_of(config)``: a pytree of the planner's numbers
  (rates, penalties), traced: sweeping them reuses the compiled program.
* ``t0`` () when the beat starts, s; ``robot_xy`` (2,) where the robot is then, mm
  (``None``: ``params.start_xy_mm``); ``wait`` static, ``False`` when every item is
  inside the workspace at ``t0`` (single beats).
* returns a :class:`Plan`: ``priority`` (N,) integer rank of each item, ``fitness`` ()
  the planner's own objective of that plan (s), ``aux`` a dict of planner-specific arrays.

The built-in planners are registered in :mod:`deltasort_jax.planners`; a new one is
one :func:`register_planner` call.
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Callable, Hashable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from ..engine.policies import check_name, reserve_name
from ..engine.simulate import MODES, simulate_beat
from ..runtime.parallel import batch_apply


class Plan(NamedTuple):
    """What a planner returns for one beat of N items.

    Fields:
        priority: (N,) int32 rank of each item (replay with the ``order`` policy).
        fitness: () the planner's own objective of the plan, s (the GA: beat time +
            miss penalty per lost item, from its own simulation).
        aux: dict of planner-specific arrays (the GA: ``perm`` (N,), ``history`` (G,)).
    """

    priority: Any
    fitness: Any
    aux: Any


class PlanResult(NamedTuple):
    """A plan and its replay by the engine; leading axes (K,) over beats from :func:`plan_run`.

    Fields:
        priority: (N,) int32 rank of each item.
        fitness: () the planner's objective of the plan, s.
        beat_time_s: () beat time of the replay (``order`` policy), s.
        misses: () int32 items the replay loses.
        strokes_mm: () total bow path length of the replay's moves, mm.
        aux: the planner's dict of extra arrays (:class:`Plan`).
    """

    priority: Any
    fitness: Any
    beat_time_s: Any
    misses: Any
    strokes_mm: Any
    aux: Any


def _same(config):
    return config


def _no_params(config):
    return ()


@dataclasses.dataclass(frozen=True, eq=False)
class Planner:
    """One planner: its pure beat function, its config type and its defaults.

    Hashed by identity (a static ``jit`` argument).

    Attributes:
        name: the name it is registered and selected by (shared namespace with the policies).
        plan_beat: ``plan_beat(key, items_xy, params, static, planner_params, *, t0,
            robot_xy, wait) -> Plan`` (module docstring).
        config_type: the type of its user-facing config.
        default_config: the config used when none is given.
        description: one line for the docs and ``--help``.
        static_of: ``config -> static`` (hashable; default: the config itself).
        params_of: ``config -> planner_params`` (a pytree of numbers; default ``()``).
        check_params: validates concrete ``planner_params`` (raise ``ValueError`` naming
            the field); returns them.
        modules: the modules whose source its plans depend on (hashed into the sweeps'
            cache keys, :func:`deltasort_jax.runtime.sweeps.cache_key` ``extra_modules``).
    """

    name: str
    plan_beat: Callable[..., Plan]
    config_type: type
    default_config: Any
    description: str = ""
    static_of: Callable[[Any], Hashable] = _same
    params_of: Callable[[Any], Any] = _no_params
    check_params: Callable[[Any], Any] = _same
    modules: tuple[str, ...] = ()

    def resolve(self, config=None):
        """``config``, or the default if ``None``; ``ValueError`` if of the wrong type."""
        if config is None:
            return self.default_config
        if not isinstance(config, self.config_type):
            raise ValueError(f"config of planner {self.name!r} must be a {self.config_type.__name__}, "
                             f"got {type(config).__name__}")
        return config


PLANNERS: dict[str, Planner] = {}


def register_planner(planner: Planner) -> Planner:
    """Register ``planner`` under ``planner.name`` (which no policy may then take).

    Raises:
        ValueError: a bad or taken name, a default config of the wrong type, or a static
            config without integer ``beat_batch`` and ``unroll``.
    """
    if not isinstance(planner, Planner):
        raise ValueError(f"register_planner takes a Planner, got {type(planner).__name__}")
    name = planner.name
    check_name("planner", name)
    if name in PLANNERS:
        raise ValueError(f"planner name {name!r} is already taken (registered: {', '.join(PLANNERS)})")
    if not callable(planner.plan_beat):
        raise ValueError(f"planner {name!r}: plan_beat must be callable")
    static = planner.static_of(planner.resolve(planner.default_config))
    for field in ("beat_batch", "unroll"):
        if not isinstance(getattr(static, field, None), int):
            raise ValueError(f"planner {name!r}: its static config must have an integer {field!r}")
    try:
        hash(static)
    except TypeError:
        raise ValueError(f"planner {name!r}: its static config must be hashable (a jit key)") from None
    reserve_name(name)
    PLANNERS[name] = planner
    return planner


def get_planner(planner: Planner | str) -> Planner:
    """The registered planner of that name (a :class:`Planner` is returned as is)."""
    if isinstance(planner, Planner):
        return planner
    try:
        return PLANNERS[planner]
    except (KeyError, TypeError):
        raise ValueError(f"planner must be one of {tuple(PLANNERS)}, got {planner!r}") from None


def configure(planner: Planner | str, **fields):
    """The planner's default config with the given fields replaced (``None`` values are
    ignored, so CLI options left out keep their defaults)."""
    planner = get_planner(planner)
    return dataclasses.replace(planner.default_config, **{k: v for k, v in fields.items() if v is not None})


def resolve_params(planner: Planner | str, config=None, dtype=np.float32, planner_params=None):
    """The traced numbers for a run: ``planner_params`` (checked) or the config's
    defaults, every floating leaf cast to ``dtype`` (the params' float type, so that
    every value of a sweep has the same abstract signature and shares one program)."""
    planner = get_planner(planner)
    pp = planner.params_of(planner.resolve(config)) if planner_params is None else planner_params
    pp = planner.check_params(pp)
    cast = lambda v: np.asarray(v, dtype) if np.asarray(v).dtype.kind == "f" else np.asarray(v)
    return jax.tree_util.tree_map(cast, pp)


def plan_and_replay(planner: Planner | str, key, items_xy, params, static, planner_params, *, t0=0.0,
                    robot_xy=None, wait: bool = True):
    """Plan one beat and replay the plan with the engine's ``order`` policy. Pure (traceable).

    Args:
        planner: a :class:`Planner` or its name.
        key: PRNG key of the beat.
        items_xy: (N, 2) items at t = 0 of the run's clock, mm.
        params: :class:`deltasort_jax.model.scene.Params` (unbatched).
        static: ``planner.static_of(config)`` (static).
        planner_params: the traced numbers (:func:`resolve_params`).
        t0: () when the beat starts, s.
        robot_xy: (2,) where the robot is at ``t0``, mm (default ``params.start_xy_mm``).
        wait: static; ``False`` when every item is inside the workspace at ``t0``.
    Returns:
        (:class:`PlanResult` of the beat, the replay's
        :class:`deltasort_jax.engine.simulate.BeatResult`).
    """
    planner = get_planner(planner)
    n = items_xy.shape[0]
    plan = planner.plan_beat(key, items_xy, params, static, planner_params, t0=t0, robot_xy=robot_xy,
                             wait=wait)
    pri = plan.priority
    if pri.shape != (n,) or not jnp.issubdtype(pri.dtype, jnp.integer):
        raise ValueError(f"planner {planner.name!r}: priority must be ({n},) integers, got {pri.shape} {pri.dtype}")
    res = simulate_beat(items_xy, params, "order", t0, robot_xy, priority=pri, unroll=static.unroll, wait=wait)
    out = PlanResult(pri, plan.fitness, res.beat_time_s, res.misses.astype(jnp.int32), res.strokes_mm, plan.aux)
    return out, res


def single_beat_kernel(planner: Planner | str, config=None):
    """Per-beat function for :func:`deltasort_jax.runtime.parallel.batch_apply`:
    ``fn(key, items_xy (N, 2), params, planner_params) -> PlanResult``, a single beat
    (t = 0, the robot at ``start_xy_mm``, every item inside the workspace).

    One function object per (planner, static config), so every call with the same
    sizes reuses one compiled program whatever the traced numbers; pass
    ``planner_params`` among ``batch_apply``'s shared arguments.
    """
    planner = get_planner(planner)
    return _single_beat_fn(planner, planner.static_of(planner.resolve(config)))


@functools.cache
def _single_beat_fn(planner: Planner, static):
    def fn(key, items_xy, params, planner_params):
        return plan_and_replay(planner, key, items_xy, params, static, planner_params, wait=False)[0]

    fn.__name__ = f"plan_single_beat_{planner.name}"
    return fn


@functools.partial(jax.jit, static_argnames=("planner", "static"))
def _plan_continuous(keys, layout_xy, params, planner_params, planner: Planner, static) -> PlanResult:
    # each beat planned once at its start (t0 = previous beat's end, robot where it
    # ended), then executed; one clock for the stream (Table 4)
    def one_beat(carry, inp):
        t, robot = carry
        out, res = plan_and_replay(planner, inp[0], inp[1], params, static, planner_params, t0=t,
                                   robot_xy=robot)
        return (res.t_end_s, res.robot_xy), out

    dtype = params.belt_speed_mm_s.dtype
    init_carry = (jnp.zeros((), dtype), jnp.asarray(params.start_xy_mm, dtype))
    return jax.lax.scan(one_beat, init_carry, (keys, layout_xy))[1]


@jax.jit
def _beat_keys(key, k_beats):
    return jax.vmap(lambda i: jax.random.fold_in(key, i))(k_beats)


def plan_run(planner: Planner | str, key, layout_xy, params, config=None, mode: str = "single", *,
             planner_params=None, devices: int | None = None) -> PlanResult:
    """Plan every beat of a layout with a planner and replay the plans.

    Args:
        planner: a :class:`Planner` or its registered name (``"ga"``).
        key: PRNG key; beat k uses ``fold_in(key, k)``, whatever the chunking or the
            number of devices (the programs differ with the chunk's batch size, so in
            float32 a plan can differ in the last bits of a fitness and hence, rarely,
            in a tie between two near-equal plans; the tests check exact equality in
            float64 with a fixed chunk).
        layout_xy: (K, N, 2) items of K beats at t = 0, mm (x ascending per beat).
        params: :class:`deltasort_jax.model.scene.Params` (unbatched); its dtype is used.
        config: the planner's config (``None`` = its default).
        mode: ``single`` -- beats independent, each from t = 0 at ``start_xy_mm``,
            planned ``beat_batch`` at a time (vmapped chunks, sharded over ``devices``,
            default all, by :func:`deltasort_jax.runtime.parallel.batch_apply`; one
            compile whatever K); ``continuous`` -- a ``lax.scan`` over beats, each
            planned at its start (t0 = previous beat's end, robot at its end point).
        planner_params: the planner's traced numbers (default: the config's); changing
            them does not recompile.
        devices: devices to shard single beats over (default all).
    Returns:
        :class:`PlanResult` of numpy arrays with a leading beat axis (K,);
        ``beat_time_s``, ``misses`` and ``strokes_mm`` come from replaying ``priority``
        with the ``order`` policy.
    """
    planner = get_planner(planner)
    config = planner.resolve(config)
    if mode not in MODES:
        raise ValueError(f"mode must be one of {MODES}, got {mode!r}")
    shape = np.shape(layout_xy)
    n_slots = np.shape(params.slots_mm)[0]
    if len(shape) != 3 or shape[2] != 2 or shape[0] < 1:
        raise ValueError(f"layout_xy must have shape (beats >= 1, items_per_beat, 2), got {shape}")
    if shape[1] != n_slots:
        raise ValueError(f"items per beat ({shape[1]}) must equal the number of slots ({n_slots})")
    if np.ndim(params.belt_speed_mm_s) != 0:
        raise ValueError("params must be unbatched (scalar fields); vmap plan_and_replay to sweep them")
    dtype = np.asarray(params.belt_speed_mm_s).dtype
    pp = resolve_params(planner, config, dtype, planner_params)
    static = planner.static_of(config)
    layout = np.asarray(layout_xy, dtype)
    keys = _beat_keys(key, jnp.arange(shape[0]))
    if mode == "single":
        x_max = float(np.asarray(params.x_max_mm))
        if np.any(layout[..., 0] > x_max):
            raise ValueError(f"in single mode every item must lie inside the workspace at the beat's "
                             f"start, x <= x_max_mm = {x_max}; got x up to {layout[..., 0].max()}")
        out = batch_apply(_single_beat_fn(planner, static), (keys, layout), (params, pp),
                          chunk_size=static.beat_batch, devices=devices)
        return out
    out = _plan_continuous(keys, jnp.asarray(layout), params, pp, planner, static)
    return jax.tree_util.tree_map(np.asarray, out)
