"""Look-ahead planners after Han, Feng & Yu (2020): ``exact``, ``dp``, ``rollout``, ``beam``.

Each plans a beat by deciding, slot by slot, with the engine's own step
(:mod:`.common`), and returns the pick order that the engine's ``order`` policy then
replays:

* :mod:`.exact` -- the subset DP over all items of a beat (at most 20), exact for single
  beats (proof in its docstring);
* :mod:`.dp` -- the DP over a sliding window of the next W items, re-planned at every
  decision;
* :mod:`.rollout` -- each of the base policy's best candidates scored by simulating the
  base policy after it; never worse than its base;
* :mod:`.beam` -- beam search a few picks deep, leaves completed by the base policy.

They are registered in :mod:`deltasort_jax.planners` (``simulate --policy exact|dp|rollout|beam``).
"""

import functools

from . import beam, dp, exact, rollout
from .common import (
    MAX_EXACT_ITEMS,
    BeamConfig,
    Beat,
    DPConfig,
    ExactConfig,
    LookaheadParams,
    RolloutConfig,
    check_config_items,
    check_lookahead_params,
    params_of,
    static_of,
)

CONFIGS = {"exact": ExactConfig, "dp": DPConfig, "rollout": RolloutConfig, "beam": BeamConfig}
# the planners that decide pick by pick, so a robot of a line can use them in the window scope
LINE_PLANNERS = {"dp": dp, "rollout": rollout, "beam": beam}


@functools.cache
def line_decider(name: str, config):
    """The hook a line's window scope calls at each decision of a robot whose policy is the
    planner ``name`` (:class:`deltasort_jax.engine.line.LineSpec` ``deciders``): the planner's
    rule over the decision's item buffer, as if the buffer were a beat whose slots are the
    robot's box from its next slot on (``docs/line.md``). Cached: the same config gives the
    same hook object, so the line's compiled program is reused."""
    if name not in LINE_PLANNERS:
        raise ValueError(f"a line robot's planner must be one of {', '.join(LINE_PLANNERS)}, got {name!r}")
    mod, static = LINE_PLANNERS[name], static_of(config)

    def hook(carry, x0, y0, entry_t, t, cand, done, params, lookahead_mm):
        beat = Beat(x0, y0, entry_t, x0.shape[0])
        return mod.decide(carry, beat, t, cand, done, params=params, static=static,
                          planner_params=LookaheadParams(lookahead_mm), wait=True)

    return hook

__all__ = [
    "CONFIGS", "LINE_PLANNERS", "line_decider", "MAX_EXACT_ITEMS", "BeamConfig", "DPConfig", "ExactConfig", "LookaheadParams", "RolloutConfig",
    "beam", "check_config_items", "check_lookahead_params", "dp", "exact", "params_of", "rollout", "static_of",
]
