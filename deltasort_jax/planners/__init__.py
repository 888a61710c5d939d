"""Planners: a whole beat planned at its start, replayed by the engine.

The interface (:class:`Planner`, :func:`plan_run`, :func:`plan_and_replay`) is in
:mod:`.base`; the built-in planners are registered here, in one place:

* ``ga`` -- the paper's GES1 / GES2 genetic algorithm (:mod:`.ga`).
* ``exact``, ``dp``, ``rollout``, ``beam`` -- the look-ahead planners after Han, Feng &
  Yu (2020): subset DP, sliding-window DP, rollout and beam search (:mod:`.lookahead`).

How to add a planner: write ``plan_beat(key, items_xy, params, static,
planner_params, *, t0, robot_xy, wait) -> Plan`` (pure, traceable), a frozen config
dataclass with at least ``beat_batch`` and ``unroll``, and call
``register_planner(Planner(name, plan_beat, ConfigType, ConfigType(), description,
static_of=..., params_of=...))``; ``plan_run(name, ...)`` then plans layouts with it.
"""

import operator

from . import ga, lookahead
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

_LOOKAHEAD_MODULES = ("base", "lookahead.common", "lookahead.exact", "lookahead.dp", "lookahead.rollout",
                      "lookahead.beam")
for _name, _module, _description in (
    ("exact", lookahead.exact, "subset DP over every item of a beat (at most 20): the best order"),
    ("dp", lookahead.dp, "sliding-window DP over the next W items (--window), re-planned at each pick"),
    ("rollout", lookahead.rollout, "rollout of a base policy (--base, --width, --horizon): never worse than it"),
    ("beam", lookahead.beam, "beam search (--beam, --horizon, --width), leaves completed by the base policy"),
):
    register_planner(Planner(
        name=_name,
        plan_beat=_module.plan_beat,
        config_type=lookahead.CONFIGS[_name],
        default_config=lookahead.CONFIGS[_name](),
        description=_description,
        static_of=lookahead.static_of,
        params_of=lookahead.params_of,
        check_params=lookahead.check_lookahead_params,
        modules=tuple(f"deltasort_jax.planners.{m}" for m in _LOOKAHEAD_MODULES),
    ))

__all__ = [
    "PLANNERS", "Plan", "PlanResult", "Planner", "configure", "ga", "get_planner", "lookahead", "plan_and_replay",
    "plan_run", "register_planner", "resolve_params", "single_beat_kernel",
]
