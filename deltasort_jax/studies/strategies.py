"""The one table of strategies: a picking policy or a planner, with a placement order.

A *strategy* is what the paper's tables compare: FS1 is the ``fs`` policy filling the
box ``bottom_to_top``, GES2 is the ``ga`` planner filling it ``top_to_bottom``. Every
place that lists strategies -- the CLI's choices, the sweeps, Tables 2-4, the matching
speed, the figures, the report and the tests -- derives them from :data:`STRATEGIES`
and :func:`get_strategy`; nothing else spells a strategy out.

Besides the paper's eight names, any registered policy or planner ``NAME`` with a
placement order ``ORDER`` is the strategy ``"NAME:ORDER"`` (``maxy:top_to_bottom``),
compared against the FS strategy of the same order.
"""

from __future__ import annotations

import dataclasses

from ..engine.policies import POLICIES, get_policy
from ..model.scene import ORDERS
from ..planners import PLANNERS

ORDER_TAG = {"bottom_to_top": "1", "top_to_bottom": "2"}  # the paper's suffixes (Fig. 5)


@dataclasses.dataclass(frozen=True)
class Strategy:
    """One row of the strategy table.

    Attributes:
        name: ``FS1`` .. ``GES2`` for the paper's, ``RUNNER:ORDER`` otherwise.
        runner: a registered policy (:mod:`deltasort_jax.engine.policies`) or planner
            (:mod:`deltasort_jax.planners`).
        order: the placement order (``deltasort_jax.ORDERS``, Fig. 5).
        family: the paper's family (``FS``, ``GRS-NC``, ``GRS``, ``GES``), or the runner.
        in_paper: one of the paper's strategies.
        color: the matplotlib colour of its curves.
    """

    name: str
    runner: str
    order: str
    family: str
    in_paper: bool = False
    color: str = "tab:gray"

    @property
    def is_planner(self) -> bool:
        return self.runner in PLANNERS

    @property
    def baseline(self) -> str:
        """The FS strategy with the same placement order (gains are against it)."""
        return next(s.name for s in PAPER_STRATEGIES if s.runner == "fs" and s.order == self.order)

    @property
    def is_baseline(self) -> bool:
        return self.name == self.baseline

    @property
    def engine_policy(self) -> str:
        """The policy whose compiled program simulates it (``greedy`` for GRS-NC)."""
        return get_policy(self.runner).engine_policy

    def lam(self, default: float) -> float:
        """The lambda it runs with: its policy's fixed lambda (GRS-NC: 0) or ``default``."""
        same_as = get_policy(self.runner).same_as
        return default if same_as is None else float(same_as[1])


PAPER_STRATEGIES = (
    Strategy("FS1", "fs", "bottom_to_top", "FS", True, "tab:blue"),
    Strategy("GRS1NC", "greedy_nc", "bottom_to_top", "GRS-NC", True, "tab:cyan"),
    Strategy("GRS1", "greedy", "bottom_to_top", "GRS", True, "tab:orange"),
    Strategy("GES1", "ga", "bottom_to_top", "GES", True, "tab:purple"),
    Strategy("FS2", "fs", "top_to_bottom", "FS", True, "tab:green"),
    Strategy("GRS2NC", "greedy_nc", "top_to_bottom", "GRS-NC", True, "tab:olive"),
    Strategy("GRS2", "greedy", "top_to_bottom", "GRS", True, "tab:red"),
    Strategy("GES2", "ga", "top_to_bottom", "GES", True, "tab:pink"),
)
STRATEGIES: dict[str, Strategy] = {s.name: s for s in PAPER_STRATEGIES}


def runners() -> tuple[str, ...]:
    """Every registered policy and planner name."""
    return tuple(POLICIES) + tuple(PLANNERS)


def get_strategy(name: str) -> Strategy:
    """The strategy ``name``: a paper name (``FS1``) or ``RUNNER:ORDER``.

    Raises:
        ValueError: naming the allowed paper names, runners and orders.
    """
    if name in STRATEGIES:
        return STRATEGIES[name]
    runner, sep, order = str(name).partition(":")
    if not sep:
        raise ValueError(f"strategy must be one of {', '.join(STRATEGIES)} or RUNNER:ORDER with RUNNER in "
                         f"{', '.join(runners())} and ORDER in {', '.join(ORDERS)}; got {name!r}")
    if runner not in POLICIES and runner not in PLANNERS:
        raise ValueError(f"strategy {name!r}: {runner!r} is not a registered policy or planner "
                         f"({', '.join(runners())})")
    if order not in ORDERS:
        raise ValueError(f"strategy {name!r}: order must be one of {', '.join(ORDERS)}, got {order!r}")
    for s in PAPER_STRATEGIES:  # FS1 and fs:bottom_to_top are one strategy
        if s.runner == runner and s.order == order:
            return s
    return Strategy(name, runner, order, runner)


def check_strategies(names, *, planners: bool = True) -> tuple[str, ...]:
    """Validate strategy names (paper names or ``RUNNER:ORDER``), dropping repeats.

    Args:
        names: the requested strategies.
        planners: whether planner strategies (GES) are allowed here (the continuous
            sweeps take policies only).
    Returns:
        The canonical names, in the given order (``fs:bottom_to_top`` -> ``FS1``).
    """
    names = tuple(names)
    if not names:
        raise ValueError(f"strategies must name at least one of {', '.join(allowed_names(planners))} "
                         "or RUNNER:ORDER")
    out = []
    for n in names:
        s = get_strategy(n)
        if s.is_planner and not planners:
            raise ValueError(f"strategy {n!r} runs the planner {s.runner!r}, but here the strategy must be one "
                             f"of {', '.join(allowed_names(False))} or POLICY:ORDER")
        out.append(s.name)
    return tuple(dict.fromkeys(out))


def allowed_names(planners: bool = True) -> tuple[str, ...]:
    """The paper's strategy names (policy ones only unless ``planners``)."""
    return tuple(s.name for s in PAPER_STRATEGIES if planners or not s.is_planner)


def canonical_index(name: str) -> int:
    """Sort key: the paper's strategies in table order, then the others."""
    names = list(STRATEGIES)
    return names.index(name) if name in STRATEGIES else len(names)


def with_baselines(names) -> tuple[str, ...]:
    """``names`` preceded by the FS baselines they are compared against."""
    return tuple(dict.fromkeys([get_strategy(s).baseline for s in names] + list(names)))


def tag(name: str) -> str:
    """The paper's order suffix of a strategy ("1" or "2"), or its order name."""
    s = get_strategy(name)
    return ORDER_TAG.get(s.order, s.order)
