"""The GA's configuration: static sizes (:class:`GASizes`) and traced numbers (:class:`GAParams`).

After evosax's split of a strategy's configuration from its ``Params``:

* :class:`GASizes` -- what shapes the compiled program (population, generations,
  tournament size, crossover kind, elite, heuristic seeding, beat chunk, scan unroll):
  frozen and hashable, a static ``jit`` argument; changing one compiles a new program.
* :class:`GAParams` -- the numbers (crossover / swap / inversion rates, miss penalty):
  a ``NamedTuple`` pytree traced by ``jit``, so sweeping them reuses one program.
* :class:`GAConfig` -- the user-facing constructor with all twelve fields as before;
  ``config.sizes`` and ``config.params`` split it (its rates become the default
  :class:`GAParams`).

A plain dataclass module with no JAX code: the NumPy GA
(:mod:`deltasort_jax.baselines.ga_reference`) takes its configuration from here and
nothing from the planner.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any, NamedTuple

import numpy as np

CROSSOVERS = ("ox1", "pmx")


class GAParams(NamedTuple):
    """The GA's traced numbers (a pytree: sweep them without recompiling).

    Fields:
        crossover_rate: probability that a child is a crossover of two parents
            (otherwise a copy of the first parent).
        swap_rate: probability that a child gets one swap of two random positions.
        inversion_rate: probability that a child gets a random segment reversed.
        miss_penalty_s: seconds added to the beat time per lost item (s).

    The rates are compared with float32 uniforms (24-bit resolution), so they act at
    float32 precision whatever their dtype.
    """

    crossover_rate: Any = 0.9
    swap_rate: Any = 0.3
    inversion_rate: Any = 0.3
    miss_penalty_s: Any = 100.0


DEFAULT_PARAMS = GAParams()
RATES = ("crossover_rate", "swap_rate", "inversion_rate")


def check_params(params: GAParams) -> GAParams:
    """Raise ``ValueError`` naming the first bad field of concrete :class:`GAParams`.

    Rates must be probabilities in [0, 1]; ``miss_penalty_s`` a finite number >= 0 s.
    Python numbers and 0-d NumPy/JAX arrays are accepted (not bools).
    """
    if not isinstance(params, GAParams):
        raise ValueError(f"ga_params must be a GAParams, got {type(params).__name__}")
    for name in RATES:
        v = getattr(params, name)
        if not _is_number(v) or not 0.0 <= float(v) <= 1.0:
            raise ValueError(f"{name} must be a probability in [0, 1], got {v!r}")
    v = params.miss_penalty_s
    if not _is_number(v) or not (math.isfinite(float(v)) and float(v) >= 0):
        raise ValueError(f"miss_penalty_s must be a finite number >= 0 s, got {v!r}")
    return params


@dataclasses.dataclass(frozen=True)
class GASizes:
    """The GA's static sizes. Frozen and hashable: the ``jit`` key of its programs.

    Attributes:
        pop_size: individuals per generation (paper: 100).
        generations: offspring generations after the initial population (paper: 300).
            Fitness evaluations per beat: ``pop_size + generations * (pop_size - elite)``.
        tournament_size: individuals drawn (with replacement) per tournament; the
            fittest wins.
        crossover: ``"pmx"`` (partially mapped, the default) or ``"ox1"`` (order
            crossover). PMX keeps genes at their positions, and a gene's position is
            (up to lost items) the slot it fills; on 32 beats at 7 mm/s (150
            generations) PMX planned beats 0.074 +- 0.003 s shorter than OX1.
        elite: best individuals copied unchanged into the next generation (their
            fitness is carried over, not recomputed).
        seed_heuristics: seed the initial population with the FS order (identity; items
            are x-sorted) and the greedy (eq. 11) order; otherwise random, as in the paper.
        beat_batch: beats planned at once (the ``batch_apply`` chunk; bounds memory).
        unroll: ``lax.scan`` unroll of the simulator's slot loop (speed only).
        fitness: ``"pointer"`` (the default: single beats where
            :func:`deltasort_jax.planners.ga.planner.pointer_form_exact` holds, as in the
            paper's scene, take the O(1)-per-slot pointer form, equal to the full
            simulation bit for bit, float32 included (tested): the whole GA 1.6x faster
            at 32 beats per device, 1.5x slower at 2 (its loops' overhead); other
            beats and scenes run the full simulation) or ``"full"`` (every plan simulated
            by the engine's beat program).
    """

    pop_size: int = 100
    generations: int = 300
    tournament_size: int = 3
    crossover: str = "pmx"
    elite: int = 2
    seed_heuristics: bool = False
    beat_batch: int = 32
    unroll: int = 1
    fitness: str = "pointer"

    def __post_init__(self) -> None:
        _int_in("pop_size", self.pop_size, 2, 1_000_000)
        if self.fitness not in FITNESS_FORMS:
            raise ValueError(f"fitness must be one of {FITNESS_FORMS}, got {self.fitness!r}")
        _int_in("generations", self.generations, 1, 1_000_000)
        _int_in("tournament_size", self.tournament_size, 1, self.pop_size)
        if self.crossover not in CROSSOVERS:
            raise ValueError(f"crossover must be one of {CROSSOVERS}, got {self.crossover!r}")
        _int_in("elite", self.elite, 0, self.pop_size - 1)
        if not isinstance(self.seed_heuristics, bool):
            raise ValueError(f"seed_heuristics must be a bool, got {self.seed_heuristics!r}")
        _int_in("beat_batch", self.beat_batch, 1, 1_000_000)
        _int_in("unroll", self.unroll, 1, 1000)

    @property
    def evaluations_per_beat(self) -> int:
        """Beat simulations per planned beat: ``pop_size + generations * (pop_size - elite)``."""
        return self.pop_size + self.generations * (self.pop_size - self.elite)


SIZES = tuple(f.name for f in dataclasses.fields(GASizes))
FITNESS_FORMS = ("pointer", "full")


@dataclasses.dataclass(frozen=True)
class GAConfig:
    """Sizes and default numbers of the GA (the fields of :class:`GASizes` and of
    :class:`GAParams`, defaults = the paper's sizes). Frozen and hashable.

    The planner's programs depend only on ``config.sizes``; the rates and the miss
    penalty given here are only the default ``config.params``, traced at run time, so
    two configs that differ only in them share one compiled program.
    """

    pop_size: int = 100
    generations: int = 300
    tournament_size: int = 3
    crossover: str = "pmx"
    crossover_rate: float = DEFAULT_PARAMS.crossover_rate
    swap_rate: float = DEFAULT_PARAMS.swap_rate
    inversion_rate: float = DEFAULT_PARAMS.inversion_rate
    elite: int = 2
    seed_heuristics: bool = False
    miss_penalty_s: float = DEFAULT_PARAMS.miss_penalty_s
    beat_batch: int = 32
    unroll: int = 1
    fitness: str = "pointer"

    def __post_init__(self) -> None:
        self.validate()

    def validate(self) -> GAConfig:
        """Raise ``ValueError`` naming the first bad field and its allowed range."""
        GASizes(**{name: getattr(self, name) for name in SIZES})
        check_params(GAParams(*(getattr(self, name) for name in GAParams._fields)))
        return self

    @property
    def sizes(self) -> GASizes:
        """The static part (the ``jit`` key)."""
        return GASizes(**{name: getattr(self, name) for name in SIZES})

    @property
    def params(self) -> GAParams:
        """The default traced numbers, as Python floats."""
        return GAParams(*(float(getattr(self, name)) for name in GAParams._fields))

    @property
    def evaluations_per_beat(self) -> int:
        return self.sizes.evaluations_per_beat


def check_config(config) -> GAConfig:
    """``None`` -> the default :class:`GAConfig`; anything else must be a valid one."""
    if config is None:
        return GAConfig()
    if not isinstance(config, GAConfig):
        raise ValueError(f"config must be a GAConfig, got {type(config).__name__}")
    return config.validate()


def _is_number(v: Any) -> bool:
    """A real scalar (Python or 0-d array), not a bool."""
    if isinstance(v, (bool, np.bool_)):
        return False
    if isinstance(v, (int, float)):
        return True
    return np.ndim(v) == 0 and np.asarray(v).dtype.kind in "iuf"


def _int_in(name: str, value: Any, lo: int, hi: int) -> None:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or not lo <= value <= hi:
        raise ValueError(f"{name} must be an integer in [{lo}, {hi}], got {value!r}")
