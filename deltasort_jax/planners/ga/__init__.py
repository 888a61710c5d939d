"""Genetic-algorithm planner (the paper's GES1 / GES2), vectorised over beats.

The paper's third strategy family plans the whole pick order of a beat with a
genetic algorithm (population 100, 300 iterations, "Numerical examples") and then
executes it (``docs/model.md#ges``). An individual is a permutation ``perm`` (N,) of the beat's items
(``perm[r]`` is the item to pick at rank ``r``); slots are filled in the fixed
placement order (``params.slots_mm``), so the permutation is the plan, and its
fitness is the engine's own simulation of it (beat time + ``miss_penalty_s`` per lost
item). By concern:

* :mod:`.config` -- :class:`GASizes` (static, the ``jit`` key), :class:`GAParams`
  (traced rates and miss penalty: sweeping them does not recompile) and the
  user-facing :class:`GAConfig` (both, the paper's defaults);
* :mod:`.operators` -- tournament selection, OX1 / PMX crossover, swap / inversion
  mutation, on one individual, and row-batched on populations (:func:`pmx_rows`,
  inversion, the row-wise ranks);
* :mod:`.planner` -- :func:`init` / :func:`ask` / :func:`tell`, the fitness (the pointer
  form :func:`pointer_fitness` for single beats where :func:`pointer_form_exact`), and
  :func:`plan_beat` (one beat; :func:`plan` is it as a planner).

The GA is registered as the planner ``"ga"`` in :mod:`deltasort_jax.planners`; plan
a layout with ``planners.plan_run("ga", key, layout, params, GAConfig(...))``.
"""

from .config import CROSSOVERS, DEFAULT_PARAMS, GAConfig, GAParams, GASizes, check_config, check_params
from .operators import (
    CROSSOVER_FNS,
    CROSSOVER_ROWS,
    inversion_mutation,
    ox1,
    pmx,
    pmx_rows,
    ranks_of,
    swap_mutation,
    tournament,
)
from .planner import (
    GAState,
    ask,
    heuristic_seeds,
    init,
    plan,
    plan_beat,
    plan_fitness,
    pointer_fitness,
    pointer_form_exact,
    population_fitness,
    tell,
)

__all__ = [
    "CROSSOVERS", "CROSSOVER_FNS", "CROSSOVER_ROWS", "DEFAULT_PARAMS", "GAConfig", "GAParams", "GASizes", "GAState", "ask",
    "check_config", "check_params", "heuristic_seeds", "init", "inversion_mutation", "ox1", "plan",
    "plan_beat", "plan_fitness", "pmx", "pmx_rows", "pointer_fitness", "pointer_form_exact", "population_fitness",
    "ranks_of",
    "swap_mutation", "tell", "tournament",
]
