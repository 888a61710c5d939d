"""Picking policies: each is one registered :class:`Policy`, a small cost function of
the step's view.

At every slot the simulator asks the policy for one cost per item and takes the
masked minimum over the candidates (items of the current beat that are not taken,
not lost, inside the workspace and still reachable: the masking is the engine's,
never the policy's). Ties go to the lowest item index, i.e. the most downstream item
at the beat's start.

Built-in policies (the paper's strategies, ``docs/model.md#strategies``):

* ``fs``        -- fixed sequence: the smallest current x first (the paper's FS).
* ``greedy_nc`` -- eqs. 7-8: ``S(B_{i-1} -> A_j) + S(A_j -> B_i)``, positions now.
* ``greedy``    -- eqs. 11-12: the same minus ``lambda * f(A_j.x)``.
* ``order``     -- a given pick order (``priority[j]`` = rank of item j), for the
  planners and for replaying a plan: the first item of the plan still available.

A user policy is one call (``docs/formats.md#extension-api-and-plugins``)::

    import deltasort_jax as ds
    ds.register_policy("maxy", lambda view, params: -view.y_mm)

after which ``simulate --policy maxy`` and the sweep strategy ``maxy:top_to_bottom``
work with no other edit (``deltasort --plugin FILE.py`` imports such a file first).
"""

from __future__ import annotations

import dataclasses
import inspect
import re
from collections.abc import Callable
from pathlib import Path
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from ..model.motion import bow_path_length
from ..model.scene import ORDERS, Scene, make_params


class StepView(NamedTuple):
    """What a policy sees at a decision. Shapes for a beat of N items (padded lanes
    included; the engine masks them). For a batch of plans of one beat the item
    fields carry trailing plan axes: (N, *P).

    Fields:
        x_mm: (N,) item x at the decision time, mm (items move in -x).
        y_mm: (N,) item y, mm.
        robot_xy_mm: (2,) where the robot is (B_{i-1}, or the start O for the first slot).
        slot_xy_mm: (2,) the slot to fill next (B_i).
        priority: (N,) rank of each item in a given plan (``order`` policy):
            non-negative integers (the engine compares ``rank * N + index`` as
            int32, so ranks must stay below 2**31 / N).
    """

    x_mm: Any
    y_mm: Any
    robot_xy_mm: Any
    slot_xy_mm: Any
    priority: Any


CostFn = Callable[[StepView, Any], Any]


@dataclasses.dataclass(frozen=True)
class Policy:
    """A picking policy: the engine picks the candidate of least ``cost_fn(view, params)``.

    Attributes:
        name: the name used by ``simulate --policy`` and in strategies ``NAME:ORDER``.
        cost_fn: ``cost_fn(view: StepView, params: Params) -> (N,)`` costs (lower is
            chosen), pure ``jax.numpy`` (it runs inside ``jit``/``vmap``).
        indexed: the cost of item j is a distinct integer congruent to j mod N (the
            ``order`` policy's ``rank * N + index``): the engine reads the choice off
            the minimum, one reduction instead of two.
        description: one line for ``--help`` and the docs.
        same_as: ``(policy, lam)`` when this policy equals another one bit for bit at
            the fixed lambda ``lam`` (GRS-NC is GRS at lambda = 0): sweeps then run both
            in one compiled program with lambda as a batched input.
        source: where the cost function is defined (a file path); part of the sweep
            cache key, so an edited plugin never reuses stale results.
        needs_plan: it ranks items by a given plan (``priority``), so it runs only where
            a plan is given (the ``order`` policy replaying a planner's order).
        item_major: the cost function works elementwise over the trailing axes of the
            view's fields and reduces, if at all, only over axis 0 (the items): a batch
            of different beats may then run as the columns of one (N, B) view
            (:func:`deltasort_jax.engine.simulate.simulate_beats`). True for the
            built-ins; a plugin opts in (``register_policy(..., item_major=True)``), else
            its batches run one beat per ``vmap`` lane, where an ``argsort`` along the
            last axis still means the items.
    """

    name: str
    cost_fn: CostFn
    indexed: bool = False
    description: str = ""
    same_as: tuple[str, float] | None = None
    source: str = ""
    needs_plan: bool = False
    item_major: bool = False

    @property
    def engine_policy(self) -> str:
        """The policy whose compiled program runs this one (itself, or ``same_as``'s)."""
        return self.same_as[0] if self.same_as else self.name


# ---------------------------------------------------------------------------------
# the built-in cost functions
# ---------------------------------------------------------------------------------
def risk_f(x_mm, params):
    """f of eq. 12, evaluated in ``f_unit`` (metres by default).

    0 for x >= 0; 1 / ((x - x_min) / unit + offset) for x_min < x < 0. Items past
    x_min are not candidates at all (the paper's "+infinity" branch would make a
    lost item the most attractive).
    """
    rel = (x_mm - params.x_min_mm) / params.f_unit_mm + params.f_offset
    return jnp.where(x_mm >= 0.0, 0.0, 1.0 / jnp.maximum(rel, params.f_offset))


def two_move_path(view: StepView, params):
    """S(B_{i-1} -> A_j) + S(A_j -> B_i) for every item (eq. 8 with eqs. 2-3's sign)."""
    rx, ry = view.robot_xy_mm[0], view.robot_xy_mm[1]
    sx, sy = view.slot_xy_mm[0], view.slot_xy_mm[1]
    d1 = jnp.sqrt((view.x_mm - rx) ** 2 + (view.y_mm - ry) ** 2)
    d2 = jnp.sqrt((view.x_mm - sx) ** 2 + (view.y_mm - sy) ** 2)
    return bow_path_length(d1, params.h_mm, params.corner_radius_mm) + bow_path_length(
        d2, params.h_mm, params.corner_radius_mm
    )


def fs_cost(view: StepView, params):
    return view.x_mm


def greedy_nc_cost(view: StepView, params):  # eqs. 7-8
    return two_move_path(view, params)


def greedy_cost(view: StepView, params):  # eq. 11
    return two_move_path(view, params) - params.lam * risk_f(view.x_mm, params)


def order_cost(view: StepView, params):
    """``rank * N + index`` as int32: distinct per item, least for the plan's first
    available item, and the item is the key mod N (an indexed cost)."""
    n = view.priority.shape[0]
    lanes = jnp.arange(n, dtype=jnp.int32).reshape((n,) + (1,) * (view.priority.ndim - 1))
    return view.priority.astype(jnp.int32) * n + lanes


# ---------------------------------------------------------------------------------
# the registry
# ---------------------------------------------------------------------------------
POLICIES: dict[str, Policy] = {}
_NAME = re.compile(r"^[a-z][a-z0-9_]{0,31}$")
# names that mean something else on the command line and in strategy strings
RESERVED_NAMES: set[str] = set()  # planners' names (planners.register_planner adds them)
_CHECK_ITEMS = 16  # items of the abstract view a new cost function is checked on


def _source_of(fn: Callable) -> str:
    try:
        source = inspect.getsourcefile(fn)
        return str(Path(source).resolve()) if source else ""
    except TypeError:  # builtins, functools.partial of builtins
        return ""


def check_cost_fn(name: str, cost_fn: CostFn, indexed: bool) -> None:
    """Trace ``cost_fn`` abstractly (``jax.eval_shape``: nothing is compiled) on a view
    of a few items and check that it returns one cost per item.

    Raises:
        ValueError: naming the policy and what is wrong (an exception inside the cost
            function, a wrong shape, a non-numeric or, for ``indexed``, a non-integer
            dtype).
    """
    n = _CHECK_ITEMS
    params = make_params(Scene(), ORDERS[0], 7.0, dtype=np.float32)
    f32 = jax.ShapeDtypeStruct((n,), jnp.float32)
    view = StepView(x_mm=f32, y_mm=f32, robot_xy_mm=jax.ShapeDtypeStruct((2,), jnp.float32),
                    slot_xy_mm=jax.ShapeDtypeStruct((2,), jnp.float32),
                    priority=jax.ShapeDtypeStruct((n,), jnp.int32))
    try:
        out = jax.eval_shape(lambda v: cost_fn(v, params), view)
    except Exception as exc:  # the user's code: report what it raised, with the policy's name
        raise ValueError(f"policy {name!r}: its cost function raised {type(exc).__name__}: {exc}") from exc
    shape = getattr(out, "shape", None)
    dtype = getattr(out, "dtype", None)
    if shape != (n,):
        raise ValueError(f"policy {name!r}: cost_fn(view, params) must return one cost per item, shape "
                         f"(N,) = ({n},) for a view of {n} items; got {shape if shape is not None else type(out)}")
    if dtype is None or not (jnp.issubdtype(dtype, jnp.floating) or jnp.issubdtype(dtype, jnp.integer)):
        raise ValueError(f"policy {name!r}: costs must be real numbers, got dtype {dtype}")
    if indexed and not jnp.issubdtype(dtype, jnp.integer):
        raise ValueError(f"policy {name!r}: an indexed policy's costs must be integers, got dtype {dtype}")


def check_name(kind: str, name) -> str:
    """The naming rule of policies and planners (one namespace: ``simulate --policy``
    takes both): a lower-case identifier of at most 32 characters."""
    if not isinstance(name, str) or not _NAME.match(name):
        raise ValueError(f"{kind} name must match [a-z][a-z0-9_]* (at most 32 characters), got {name!r}")
    return name


def register_policy(name: str, cost_fn: CostFn, *, indexed: bool = False, description: str = "",
                    same_as: tuple[str, float] | None = None, item_major: bool = False) -> Policy:
    """Register a picking policy under ``name``; returns its :class:`Policy`.

    Args:
        name: lower-case identifier (``[a-z][a-z0-9_]*``, at most 32 characters), not
            one of the registered policies or planners.
        cost_fn: ``cost_fn(view, params) -> (N,)`` costs; the candidate of least cost
            is picked (ties: the lowest item index). ``view`` is a :class:`StepView`,
            ``params`` the traced :class:`deltasort_jax.Params`.
        indexed: see :class:`Policy`.
        description: one line for the docs and ``--help``.
        same_as: see :class:`Policy`.
        item_major: see :class:`Policy` (default False: safe for any cost function).

    Raises:
        ValueError: a bad or taken name, a cost function that is not callable or
            does not return (N,) real costs (checked abstractly, nothing compiles).
    """
    check_name("policy", name)
    if name in POLICIES or name in RESERVED_NAMES:
        raise ValueError(f"policy name {name!r} is already taken (registered: {', '.join(POLICIES)}; "
                         f"reserved: {', '.join(sorted(RESERVED_NAMES))})")
    if not callable(cost_fn):
        raise ValueError(f"policy {name!r}: cost_fn must be callable, got {type(cost_fn).__name__}")
    if same_as is not None and (same_as[0] not in POLICIES or POLICIES[same_as[0]].same_as is not None):
        raise ValueError(f"policy {name!r}: same_as must name a registered policy that is not itself an "
                         f"alias, got {same_as[0]!r}")
    check_cost_fn(name, cost_fn, bool(indexed))
    return _add(Policy(name, cost_fn, bool(indexed), description, same_as, _source_of(cost_fn),
                       item_major=bool(item_major)))


def _add(policy: Policy) -> Policy:
    POLICIES[policy.name] = policy
    return policy


def reserve_name(name: str) -> None:
    """Keep ``name`` from being registered as a policy (a planner's name)."""
    if name in POLICIES:
        raise ValueError(f"name {name!r} is already a registered policy")
    RESERVED_NAMES.add(name)


def get_policy(name: str) -> Policy:
    """The registered policy ``name``; ``ValueError`` listing the registered ones if absent."""
    try:
        return POLICIES[name]
    except KeyError:
        raise ValueError(f"policy must be one of {tuple(POLICIES)}, got {name!r}") from None


def standalone_policies() -> tuple[str, ...]:
    """The registered policies that need no plan (all but ``order``)."""
    return tuple(n for n, p in POLICIES.items() if not p.needs_plan)


def check_policy(policy: str, allowed=None) -> str:
    """``policy`` if it is registered (and in ``allowed``, when given); else ``ValueError``."""
    allowed = tuple(POLICIES) if allowed is None else tuple(allowed)
    if policy not in allowed:
        raise ValueError(f"policy must be one of {allowed}, got {policy!r}")
    return policy


# the built-ins (registered without the abstract check: importing the package must not
# start JAX's backend, so that ``deltasort --devices N`` can still set the device count)
_add(Policy("fs", fs_cost, description="fixed sequence: the most downstream item first (FS)", item_major=True))
_add(Policy("greedy_nc", greedy_nc_cost, same_as=("greedy", 0.0), item_major=True,
            description="greedy without the cost function: shortest two-move path (eqs. 7-8)"))
_add(Policy("greedy", greedy_cost, description="greedy with the risk cost of eqs. 11-12 (GRS)", item_major=True))
_add(Policy("order", order_cost, indexed=True, item_major=True, description="a given pick order (plans, replays)",
            needs_plan=True))
