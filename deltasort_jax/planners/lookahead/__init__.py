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

from . import beam, dp, exact, rollout
from .common import (
    MAX_EXACT_ITEMS,
    BeamConfig,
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

__all__ = [
    "CONFIGS", "MAX_EXACT_ITEMS", "BeamConfig", "DPConfig", "ExactConfig", "LookaheadParams", "RolloutConfig",
    "beam", "check_config_items", "check_lookahead_params", "dp", "exact", "params_of", "rollout", "static_of",
]
