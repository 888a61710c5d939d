"""Planners: a whole beat planned at its start, replayed by the engine.

The interface (:class:`Planner`, :func:`plan_run`, :func:`plan_and_replay`) is in
:mod:`.base`; the built-in planners are registered here, in one place:

* ``ga`` -- the paper's GES1 / GES2 genetic algorithm (:mod:`.ga`).

How to add a planner: write ``plan_beat(key, items_xy, params, static,
planner_params, *, t0, robot_xy, wait) -> Plan`` (pure, traceable), a frozen config
dataclass with at least ``beat_batch`` and ``unroll``, and call
``register_planner(Planner(name, plan_beat, ConfigType, ConfigType(), description,
static_of=..., params_of=...))``; ``plan_run(name, ...)`` then plans layouts with it.
"""

import operator

from . import ga
from .base import (
    PLANNERS,
    Plan,
    Planner,
    PlanResult,
    configure,
    get_planner,
    plan_and_replay,
    plan_run,
    register_planner,
    resolve_params,
    single_beat_kernel,
)

register_planner(Planner(
    name="ga",
    plan_beat=ga.plan,
    config_type=ga.GAConfig,
    default_config=ga.GAConfig(),
    description="genetic algorithm over pick orders (the paper's GES, population 100 x 300 generations)",
    static_of=operator.attrgetter("sizes"),
    params_of=operator.attrgetter("params"),
    check_params=ga.check_params,
    modules=tuple(f"deltasort_jax.planners.{m}" for m in ("base", "ga.config", "ga.operators", "ga.planner")),
))

__all__ = [
    "PLANNERS", "Plan", "PlanResult", "Planner", "configure", "ga", "get_planner", "plan_and_replay",
    "plan_run", "register_planner", "resolve_params", "single_beat_kernel",
]
