"""The paper's experiments with statistics: Tables 2-4 and the matching speed.

Each ``run_*`` function validates its input (``ValueError`` before anything is
compiled), runs its sweeps through :mod:`deltasort_jax.runtime.sweeps` (chunked, sharded,
resumable), writes tidy CSVs atomically into ``ctx.out_dir`` and returns a summary
dict. Sampling conventions (so every number can be replayed with ``deltasort
simulate``):

* single beat ``i`` of an experiment with ``--seed S`` is ``random_beats(PRNGKey(S +
  i), scene, 1)`` -- ``deltasort simulate --seed S+i --beats 1``; the paper's
  10-beat protocol is beats ``i = 0 .. 9`` of the same sample;
* continuous run ``i`` (Table 4, matching speed) is the 50-beat stream
  ``random_beats(PRNGKey(S + i), scene, 50, stream=True)`` --
  ``deltasort simulate --mode continuous --seed S+i --beats 50``;
* every strategy and speed sees the same layouts (common random numbers), so gains
  are paired comparisons;
* GES beat ``i`` is planned with key ``fold_in(PRNGKey(S), i)`` (what
  ``ga.plan_run(PRNGKey(S), layout)`` uses for beat ``i`` of the stacked sample).

Statistics: means with Student-t 95 % intervals; gains ``P = (BT_FS - BT_X) / BT_FS``
with a paired delta-method interval (:func:`ratio_gain`); success rates with Wilson
intervals.
"""

from __future__ import annotations

import dataclasses
import functools
import importlib.util
import math
import sys
import time
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from ..engine.policies import STRATEGIES
from ..model.scene import ORDERS, Scene, make_params
from ..runtime.sweeps import Design, atomic_write_csv, check_seed, is_writer, simulate_design

TABLE2_STRATEGIES = ("FS1", "GES1", "GRS1", "FS2", "GES2", "GRS2")
TABLE2_EXTRA = ("GRS1NC", "GRS2NC")  # not in the paper's Table 2; their BT feeds L_beat / BT
TABLE3_STRATEGIES = ("FS1", "GRS1", "FS2", "GRS2")
TABLE3_SPEEDS = (6.0, 6.5, 7.0, 7.5, 8.0, 8.5)
TABLE4_STRATEGIES = ("FS1", "GRS1NC", "GRS1", "FS2", "GRS2NC", "GRS2")
TABLE4_SPEEDS = (6.5, 7.0, 7.14, 7.41, 7.5, 7.72, 8.0, 8.5)
MATCHING_STRATEGIES = TABLE4_STRATEGIES
# The paper's matching speeds ("Numerical examples", the paragraph after Table 4):
# 7.14 mm/s for FS1 and FS2, 7.41 GRS1NC, 7.5 GRS1, 7.72 GRS2NC, 8.0 GRS2.
PAPER_MATCHING_SPEED = {"FS1": 7.14, "FS2": 7.14, "GRS1NC": 7.41, "GRS1": 7.5,
                        "GRS2NC": 7.72, "GRS2": 8.0}
SIM_POLICIES = ("fs", "greedy")  # greedy_nc runs as greedy with lambda = 0 (engine_policy)
LEVEL = 0.95


# ---------------------------------------------------------------------------------
# context, validation
# ---------------------------------------------------------------------------------
@dataclasses.dataclass
class Context:
    """Where and how the experiments run.

    Attributes:
        scene: the scene (everything but the swept fields).
        out_dir: where CSVs go.
        cache_dir: chunk cache of the sweeps (``None``: no caching).
        progress: tqdm bars on stderr.
        devices: JAX devices to shard over (``None``: all).
        chunk_single: single beats per chunk.
        chunk_continuous: continuous runs per chunk.
        chunk_ga: GES beats per chunk.
        dtype: float dtype of the simulation.
    """

    scene: Scene = dataclasses.field(default_factory=Scene)
    out_dir: Path = Path("results")
    cache_dir: Path | None = None
    progress: bool = True
    devices: int | None = None
    chunk_single: int = 2048
    chunk_continuous: int = 200  # = the default stream count: no padded runs
    chunk_ga: int = 4
    dtype: Any = np.float32

    def __post_init__(self) -> None:
        self.out_dir = Path(self.out_dir)
        for name in ("chunk_single", "chunk_continuous", "chunk_ga"):
            check_count(name, getattr(self, name), 1, 1_000_000)

    def write_csv(self, name: str, df: pd.DataFrame) -> Path:
        path = self.out_dir / name
        if is_writer():
            atomic_write_csv(path, df)
        return path


def check_count(name: str, value: Any, lo: int, hi: int) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or not lo <= value <= hi:
        raise ValueError(f"{name} must be an integer in [{lo}, {hi}], got {value!r}")
    return int(value)


def check_strategies(names, allowed) -> tuple[str, ...]:
    names = tuple(names)
    if not names:
        raise ValueError(f"strategies must name at least one of {', '.join(allowed)}")
    for s in names:
        if s not in allowed:
            raise ValueError(f"strategy must be one of {', '.join(allowed)}, got {s!r}")
    return tuple(dict.fromkeys(names))


def check_speeds(speeds, scene: Scene, name: str = "speeds") -> tuple[float, ...]:
    """Belt speeds in mm/s: finite, > 0 and at most the scene's largest allowed speed."""
    vals = tuple(float(v) for v in np.atleast_1d(np.asarray(speeds, dtype=np.float64)))
    if not vals:
        raise ValueError(f"{name} must list at least one belt speed")
    vmax = scene.max_belt_speed_mm_s
    for v in vals:
        if not (math.isfinite(v) and 0.0 < v <= vmax):
            raise ValueError(f"{name}: a belt speed must be in (0, {vmax:.1f}] mm/s for this scene, got {v}")
    return vals


def policy_strategies() -> tuple[str, ...]:
    """Strategies simulated by a policy of the engine (all but the GA's)."""
    return tuple(s for s, (p, _) in STRATEGIES.items() if p != "ga")


def baseline_of(strategy: str) -> str:
    """FS1 for the bottom-to-top strategies, FS2 for the top-to-bottom ones."""
    return "FS1" if STRATEGIES[strategy][1] == "bottom_to_top" else "FS2"


def ga_available() -> bool:
    return importlib.util.find_spec("deltasort_jax.planners.ga") is not None


# ---------------------------------------------------------------------------------
# statistics
# ---------------------------------------------------------------------------------
def t_quantile(df: int, level: float = LEVEL) -> float:
    from scipy import stats

    return float(stats.t.ppf(0.5 + level / 2.0, df)) if df >= 1 else math.nan


def mean_ci(x, level: float = LEVEL) -> dict[str, float]:
    """Mean, SD (ddof 1) and Student-t interval of the mean of a 1-D sample."""
    x = np.asarray(x, dtype=np.float64).ravel()
    n = x.size
    if n == 0:
        return {"n": 0, "mean": math.nan, "sd": math.nan, "lo": math.nan, "hi": math.nan}
    mean = float(x.mean())
    if n < 2:
        return {"n": 1, "mean": mean, "sd": math.nan, "lo": math.nan, "hi": math.nan}
    sd = float(x.std(ddof=1))
    half = t_quantile(n - 1, level) * sd / math.sqrt(n)
    return {"n": n, "mean": mean, "sd": sd, "lo": mean - half, "hi": mean + half}


def ratio_gain(fs, x, level: float = LEVEL) -> dict[str, float]:
    """Gain of X over FS on the same layouts, ``P = 100 (mean(fs) - mean(x)) / mean(fs)``.

    The interval is the paired delta-method (linearisation) interval of the ratio
    ``r = mean(x) / mean(fs)``: ``z_i = (x_i - r fs_i) / mean(fs)``, ``se = sd(z) /
    sqrt(n)``, ``P in 100 (1 - r -+ t se)``; it accounts for the uncertainty of both
    means and their correlation (same layouts).
    """
    fs = np.asarray(fs, dtype=np.float64).ravel()
    x = np.asarray(x, dtype=np.float64).ravel()
    if fs.shape != x.shape:
        raise ValueError(f"paired samples must have the same length, got {fs.size} and {x.size}")
    n = fs.size
    if n == 0:
        return {"n": 0, "gain": math.nan, "lo": math.nan, "hi": math.nan}
    mf = fs.mean()
    r = x.mean() / mf
    gain = 100.0 * (1.0 - r)
    if n < 2:
        return {"n": 1, "gain": float(gain), "lo": math.nan, "hi": math.nan}
    z = (x - r * fs) / mf
    half = t_quantile(n - 1, level) * z.std(ddof=1) / math.sqrt(n)
    return {"n": n, "gain": float(gain), "lo": float(100.0 * (1.0 - r - half)),
            "hi": float(100.0 * (1.0 - r + half))}


def wilson(k: int, n: int, level: float = LEVEL) -> tuple[float, float]:
    """Wilson score interval of a binomial proportion k / n."""
    from scipy import stats

    if n == 0:
        return math.nan, math.nan
    z = float(stats.norm.ppf(0.5 + level / 2.0))
    p = k / n
    den = 1.0 + z * z / n
    centre = (p + z * z / (2 * n)) / den
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / den
    return max(0.0, centre - half), min(1.0, centre + half)


def paired_sd_ratio(a, b, level: float = LEVEL) -> dict[str, float]:
    """SD(b) / SD(a) for paired samples, with the Pitman-Morgan test of equal variances.

    Pitman-Morgan: var(a) = var(b) iff corr(a + b, a - b) = 0; ``t = r sqrt((n - 2) / (1 - r^2))``
    with n - 2 degrees of freedom. ``p`` is the two-sided p-value.
    """
    from scipy import stats

    a = np.asarray(a, dtype=np.float64).ravel()
    b = np.asarray(b, dtype=np.float64).ravel()
    n = a.size
    if n < 3 or a.std() == 0:
        return {"ratio": math.nan, "p": math.nan}
    ratio = float(b.std(ddof=1) / a.std(ddof=1))
    s, d = a + b, a - b
    if s.std() == 0 or d.std() == 0:
        return {"ratio": ratio, "p": math.nan}
    r = float(np.corrcoef(s, d)[0, 1])
    t = r * math.sqrt((n - 2) / max(1.0 - r * r, 1e-300))
    return {"ratio": ratio, "p": float(2 * stats.t.sf(abs(t), n - 2))}


def consistent_with_mean_of(paper_value: float, ours, m: int = 10, level: float = LEVEL):
    """Is a mean of ``m`` draws equal to ``paper_value`` plausible under our distribution?

    Two-sided test of ``paper - mean(ours)`` against its standard error
    ``sd(ours) sqrt(1/m + 1/n)`` with a t quantile at ``m - 1`` degrees of freedom
    (the paper's tables are means over 10 beats). Returns (consistent, z).
    """
    ours = np.asarray(ours, dtype=np.float64).ravel()
    if not math.isfinite(paper_value) or ours.size < 2:
        return None, math.nan
    se = ours.std(ddof=1) * math.sqrt(1.0 / m + 1.0 / ours.size)
    diff = paper_value - ours.mean()
    if se == 0:
        return bool(diff == 0), math.inf if diff else 0.0
    z = diff / se
    return bool(abs(z) <= t_quantile(m - 1, level)), float(z)


# ---------------------------------------------------------------------------------
# the paper's numbers
# ---------------------------------------------------------------------------------
def paper_table(n: int, as_str: bool = False) -> pd.DataFrame:
    """Table ``n`` (2, 3 or 4) of the paper from ``deltasort_jax/data`` (as printed)."""
    path = resources.files("deltasort_jax") / "data" / f"table{n}.csv"
    with resources.as_file(path) as p:
        return pd.read_csv(p, dtype=str, keep_default_na=False) if as_str else pd.read_csv(p)


def paper_table2_stats() -> dict[str, dict[str, float]]:
    """Per strategy of Table 2: mean BT, SD, mean gain P, mean ST (NaN where absent)."""
    t2 = paper_table(2).set_index("beat")
    out = {}
    for s in TABLE2_STRATEGIES:
        row = {"mean": t2.loc["mean", f"BT_{s}_s"], "sd": t2.loc["sd", f"BT_{s}_s"],
               "gain": math.nan, "st": math.nan}
        if not s.startswith("FS"):
            row["gain"] = t2.loc["mean", f"P_{s}_pct"]
            row["st"] = t2.loc["mean", f"ST_{s}_s"]
        out[s] = {k: float(v) for k, v in row.items()}
    return out


# ---------------------------------------------------------------------------------
# sweeps of the simulator
# ---------------------------------------------------------------------------------
def engine_policy(strategy: str) -> tuple[str, float | None]:
    """The simulator policy that runs ``strategy``, and its lambda override.

    GRS-NC (eqs. 7-8) is GRS (eq. 11) with lambda = 0 -- the same cost, bit for bit
    (``S1 + S2 - 0 * f`` with f finite) -- so both run in one compiled ``greedy``
    program with lambda as a batched input (tested against the ``greedy_nc`` policy).
    """
    policy = STRATEGIES[strategy][0]
    if policy == "greedy_nc":
        return "greedy", 0.0
    return policy, None


def _policy_groups(strategies) -> dict[str, list[str]]:
    groups: dict[str, list[str]] = {}
    for s in strategies:
        policy, _ = engine_policy(s)
        if policy in SIM_POLICIES:
            groups.setdefault(policy, []).append(s)
    return groups


def _lams(strategies, lam: float | None, scene: Scene) -> np.ndarray:
    base = scene.lambda_ if lam is None else lam
    out = []
    for s in strategies:
        override = engine_policy(s)[1]
        out.append(base if override is None else override)
    return np.asarray(out, dtype=np.float64)


def single_beats(ctx: Context, policy: str, strategies, seed: int, n: int, speeds,
                 lam: float | None = None) -> dict[str, dict[str, np.ndarray]]:
    """Single beats ``seed .. seed + n - 1`` at each speed, for strategies of one policy.

    Returns:
        ``{strategy: {"beat_time_s": (n_speeds, n), "misses": (n_speeds, n),
        "strokes_mm": (n_speeds, n)}}``.
    """
    # a canonical order of the strategies, so that Table 2 and the matching speed's BT
    # (same seeds and speed) have the same design and share the cached chunks
    strategies = sorted(strategies, key=list(STRATEGIES).index)
    orders = [STRATEGIES[s][1] for s in strategies]
    speeds = np.asarray(speeds, dtype=np.float64)
    o_idx = np.array([ORDERS.index(o) for o in orders])
    lams = _lams(strategies, lam, ctx.scene)
    k = np.arange(len(strategies))
    grid_k, grid_v, grid_s = np.meshgrid(k, speeds, seed + np.arange(n), indexing="ij")
    design = Design(grid_s.ravel(), grid_v.ravel(), o_idx[grid_k.ravel()], lams[grid_k.ravel()])
    res = simulate_design(f"single-{policy}", ctx.scene, policy, "single", 1, design,
                          chunk_size=ctx.chunk_single, dtype=ctx.dtype, cache_dir=ctx.cache_dir,
                          progress=ctx.progress, devices=ctx.devices)
    shape = (len(orders), speeds.size, n)
    return {s: {f: v[:, 0].reshape(shape)[i] for f, v in res.items()} for i, s in enumerate(strategies)}


def continuous_runs(ctx: Context, policy: str, strategies, seeds, speeds, n_beats: int,
                    lam: float | None = None, name: str | None = None, progress: bool | None = None):
    """Continuous ``n_beats`` runs of the streams ``seeds`` (B,) at ``speeds``.

    ``speeds`` is (n_speeds,) -- every seed at every speed -- or (n_strategies, B) --
    one speed per strategy and seed (bisection steps).

    Returns:
        ``{strategy: {field: (n_speeds, B) or (B,)}}`` with the fields of
        :func:`deltasort_jax.runtime.sweeps.run_kernel` (continuous).
    """
    seeds = np.asarray(seeds, dtype=np.int64)
    speeds = np.asarray(speeds, dtype=np.float64)
    o_idx = np.array([ORDERS.index(STRATEGIES[s][1]) for s in strategies])
    lams = _lams(strategies, lam, ctx.scene)
    k = np.arange(len(strategies))
    if speeds.ndim == 1:
        grid_k, grid_v, grid_s = np.meshgrid(k, speeds, seeds, indexing="ij")
        shape = (len(strategies), speeds.size, seeds.size)
    else:
        if speeds.shape != (len(strategies), seeds.size):
            raise ValueError(f"per-run speeds must have shape {(len(strategies), seeds.size)}")
        grid_k = np.broadcast_to(k[:, None], speeds.shape)
        grid_v = speeds
        grid_s = np.broadcast_to(seeds[None, :], speeds.shape)
        shape = speeds.shape
    design = Design(grid_s.ravel(), grid_v.ravel(), o_idx[grid_k.ravel()], lams[grid_k.ravel()])
    res = simulate_design(name or f"continuous-{policy}-{n_beats}", ctx.scene, policy, "continuous",
                          n_beats, design, chunk_size=ctx.chunk_continuous, dtype=ctx.dtype,
                          cache_dir=ctx.cache_dir, progress=ctx.progress if progress is None else progress,
                          devices=ctx.devices)
    return {s: {f: v.reshape(shape)[i] for f, v in res.items()} for i, s in enumerate(strategies)}


def planning_time_per_beat(ctx: Context, strategy: str, seed: int, speed: float, repeats: int = 3) -> float:
    """Wall time per beat of one compiled chunk of single beats (batch wall / beats).

    The program is the sweep's (same function, chunk shape and devices); it is run
    once untimed (compilation, if needed), then ``repeats`` times; the best is kept.
    """
    from ..runtime.parallel import batch_apply, chunk_plan, get_devices
    from ..runtime.sweeps import beats_for_seeds, run_kernel

    width = chunk_plan(ctx.chunk_single, ctx.chunk_single, len(get_devices(ctx.devices)))
    scene = ctx.scene
    policy, order = engine_policy(strategy)[0], STRATEGIES[strategy][1]
    (lam,) = _lams([strategy], None, scene)
    params = make_params(scene, order, speed, dtype=ctx.dtype)
    layouts = beats_for_seeds(seed + np.arange(width), scene, 1, False, ctx.dtype)
    batched = (layouts, np.full(width, speed, ctx.dtype), np.broadcast_to(params.slots_mm, (width,) + params.slots_mm.shape),
               np.full(width, lam, ctx.dtype))
    fn = run_kernel(policy, "single")
    call = lambda: batch_apply(fn, batched, (params,), chunk_size=width, devices=ctx.devices)
    call()
    best = math.inf
    for _ in range(repeats):
        t0 = time.perf_counter()
        call()
        best = min(best, time.perf_counter() - t0)
    return best / width


# ---------------------------------------------------------------------------------
# GES: the GA planner over single beats
# ---------------------------------------------------------------------------------
_WARM: set = set()


@functools.cache
def ges_kernel(config):
    """Per-example GES function for ``batch_apply``: ``fn(key, items (N, 2), params)``.

    Plans the beat with :func:`deltasort_jax.planners.ga.plan_beat` and replays the plan with
    the ``order`` policy (the engine's simulation gives the reported beat time).
    """
    import jax.numpy as jnp

    from ..engine.simulate import simulate_beat
    from ..planners.ga import plan_beat, ranks_of

    def fn(key, items_xy, params):
        perm, fitness, _ = plan_beat(key, items_xy, params, config, wait=False)  # single beats never wait
        res = simulate_beat(items_xy, params, "order", priority=ranks_of(perm), unroll=config.unroll,
                            wait=False)
        return {"beat_time_s": res.beat_time_s, "misses": res.misses.astype(jnp.int32),
                "fitness": fitness, "strokes_mm": res.strokes_mm}

    fn.__name__ = "ges_kernel"
    return fn


def ges_single_beats(ctx: Context, strategy: str, seed: int, n: int, config, speed: float):
    """GES beats ``seed .. seed + n - 1`` (the first n of the single-beat sample).

    Returns ``{"beat_time_s", "misses", "fitness", "plan_wall_s_per_beat",
    "includes_compile"}``, each (n,). ``plan_wall_s_per_beat`` is the wall time of the
    beat's chunk divided by the beats planned in it (padding included);
    ``includes_compile`` marks chunks whose call compiled the program.
    """
    import jax

    from ..runtime.parallel import batch_apply, chunk_plan, get_devices
    from ..runtime.sweeps import beats_for_seeds, run_chunked

    scene = ctx.scene
    order = STRATEGIES[strategy][1]
    params = make_params(scene, order, speed, dtype=ctx.dtype)
    n_dev = len(get_devices(ctx.devices))
    width = chunk_plan(min(ctx.chunk_ga, n), min(ctx.chunk_ga, n), n_dev)
    fn = ges_kernel(config)
    base = jax.random.PRNGKey(seed)

    def compute(lo, hi):
        idx = np.arange(lo, lo + width).clip(max=hi - 1)
        items = beats_for_seeds(seed + idx, scene, 1, False, ctx.dtype)[:, 0]
        keys = np.asarray(jax.vmap(lambda i: jax.random.fold_in(base, i))(idx))
        warm_key = (config, width, n_dev, np.dtype(ctx.dtype).name)
        t0 = time.perf_counter()
        out = batch_apply(fn, (keys, items), (params,), chunk_size=width, devices=ctx.devices)
        wall = time.perf_counter() - t0
        compiled = warm_key not in _WARM
        _WARM.add(warm_key)
        out = {f: np.asarray(v)[: hi - lo] for f, v in out.items()}
        out["plan_wall_s_per_beat"] = np.full(hi - lo, wall / width)
        out["includes_compile"] = np.full(hi - lo, compiled)
        return out

    cfg = {"scene": scene.to_dict(), "order": order, "speed": speed, "seed": seed, "width": width,
           "ga": dataclasses.asdict(config), "dtype": np.dtype(ctx.dtype).name}
    return run_chunked(f"ges-{strategy}", n, width, compute, config=cfg, cache_dir=ctx.cache_dir,
                       progress=ctx.progress, unit="beat", extra_modules=("deltasort_jax.planners.ga",))


def ges_planning_time(results: dict[str, dict]) -> dict[str, tuple[float, str]]:
    """Planning time per beat of each GES strategy from chunks that did not compile.

    A strategy whose chunks all compiled (one chunk) borrows the median of the other
    GES strategy's clean chunks (same program); the note says so.
    """
    clean = {s: r["plan_wall_s_per_beat"][~r["includes_compile"].astype(bool)] for s, r in results.items()}
    pooled = np.concatenate([v for v in clean.values()]) if clean else np.array([])
    out = {}
    for s, v in clean.items():
        if v.size:
            out[s] = (float(np.median(v)), "")
        elif pooled.size:
            out[s] = (float(np.median(pooled)), "planning time from the other GES strategy's chunks")
        else:
            out[s] = (math.nan, "no chunk ran without compilation (raise --ges-beats)")
    return out


# ---------------------------------------------------------------------------------
# Table 2
# ---------------------------------------------------------------------------------
def run_table2(ctx: Context, *, seed: int = 0, beats: int = 1000, protocol_beats: int = 10,
               ges_beats: int = 32, speed: float = 7.0, strategies=TABLE2_STRATEGIES + TABLE2_EXTRA,
               ga_config=None) -> dict:
    """Table 2 at ``speed``: the 10-beat protocol and statistics over ``beats`` beats.

    Writes ``table2_beats.csv`` (the paper's layout, one row per protocol beat, then
    ``mean`` and ``sd``), ``table2_stats.csv`` (one row per strategy) and
    ``table2_samples.csv`` (every beat time).
    """
    seed = check_seed(seed)
    beats = check_count("beats", beats, 2, 10_000_000)
    protocol_beats = check_count("protocol_beats", protocol_beats, 1, beats)
    ges_beats = check_count("ges_beats", ges_beats, 0, beats)
    (speed,) = check_speeds([speed], ctx.scene, "speed")
    strategies = check_strategies(strategies, tuple(STRATEGIES))
    strategies = tuple(dict.fromkeys([baseline_of(s) for s in strategies] + list(strategies)))
    ges = [s for s in strategies if STRATEGIES[s][0] == "ga"]
    ga_note = ""
    if ges:
        if not ga_available():
            ga_note = "deltasort_jax.planners.ga is not available: GES was not run"
        elif ges_beats == 0:
            ga_note = "GES not run (--ges-beats 0)"
        else:
            from ..planners.ga import GAConfig

            ga_config = ga_config or GAConfig()
    run_ges = bool(ges) and not ga_note

    samples: dict[str, dict[str, np.ndarray]] = {}
    planning: dict[str, tuple[float, str]] = {}
    for policy, group in _policy_groups(strategies).items():
        res = single_beats(ctx, policy, group, seed, beats, [speed])
        for s in group:
            samples[s] = {f: v[0] for f, v in res[s].items()}
            planning[s] = (planning_time_per_beat(ctx, s, seed, speed), "")
    if run_ges:
        ges_res = {s: ges_single_beats(ctx, s, seed, ges_beats, ga_config, speed) for s in ges}
        planning.update(ges_planning_time(ges_res))
        for s in ges:
            samples[s] = {"beat_time_s": ges_res[s]["beat_time_s"], "misses": ges_res[s]["misses"],
                          "strokes_mm": ges_res[s]["strokes_mm"]}

    paper = paper_table2_stats()
    # ---- the 10-beat protocol, in the paper's column layout
    protocol = pd.DataFrame({"beat": [str(i + 1) for i in range(protocol_beats)]})
    for s in TABLE2_STRATEGIES:
        if s not in strategies:
            continue
        base = samples[baseline_of(s)]["beat_time_s"][:protocol_beats].astype(np.float64)
        bt = np.full(protocol_beats, np.nan)
        if s in samples:
            got = samples[s]["beat_time_s"][:protocol_beats].astype(np.float64)
            bt[: got.size] = got
        protocol[f"BT_{s}_s"] = bt
        if not s.startswith("FS"):
            protocol[f"P_{s}_pct"] = 100.0 * (base - bt) / base
            st = planning.get(s, (math.nan, ""))[0] if s in samples else math.nan
            protocol[f"ST_{s}_s"] = np.where(np.isfinite(bt), st, np.nan)
    protocol["seed"] = seed + np.arange(protocol_beats)
    num = protocol.drop(columns=["beat", "seed"])
    mean_row = num.mean(axis=0, skipna=True)
    sd_row = num.std(axis=0, ddof=1)
    sd_row[[c for c in num.columns if not c.startswith("BT_")]] = np.nan
    extra = pd.DataFrame([{"beat": "mean", **mean_row.to_dict()}, {"beat": "sd", **sd_row.to_dict()}])
    protocol = pd.concat([protocol, extra], ignore_index=True)
    protocol["seed"] = protocol["seed"].astype("Int64")

    # ---- statistics over the whole sample
    rows = []
    for s in strategies:
        base_name = baseline_of(s)
        row: dict[str, Any] = {"strategy": s, "baseline": base_name, "belt_speed_mm_s": speed}
        pv = paper.get(s, {"mean": math.nan, "sd": math.nan, "gain": math.nan, "st": math.nan})
        if s not in samples:
            row.update(n_beats=0, note=ga_note)
            for k in ("mean_beat_time_s", "sd_beat_time_s", "ci95_low_s", "ci95_high_s", "gain_pct",
                      "gain_ci95_low_pct", "gain_ci95_high_pct", "mean_beat_gain_pct",
                      "planning_s_per_beat", "planning_s_per_step", "protocol_mean_beat_time_s",
                      "missed_items"):
                row[k] = math.nan
        else:
            bt = samples[s]["beat_time_s"].astype(np.float64)
            m = mean_ci(bt)
            base = samples[base_name]["beat_time_s"][: bt.size].astype(np.float64)
            g = ratio_gain(base, bt)
            per_beat_gain = 100.0 * (base - bt) / base
            st, st_note = planning[s]
            note = st_note
            if s in ges:
                note = "; ".join(x for x in (f"GES on the first {bt.size} beats (GA: pop "
                                             f"{ga_config.pop_size}, {ga_config.generations} generations)",
                                             st_note) if x)
            row.update(
                n_beats=bt.size, mean_beat_time_s=m["mean"], sd_beat_time_s=m["sd"],
                ci95_low_s=m["lo"], ci95_high_s=m["hi"],
                gain_pct=g["gain"] if s != base_name else 0.0,
                gain_ci95_low_pct=g["lo"] if s != base_name else math.nan,
                gain_ci95_high_pct=g["hi"] if s != base_name else math.nan,
                mean_beat_gain_pct=float(per_beat_gain.mean()) if s != base_name else 0.0,
                planning_s_per_beat=st, planning_s_per_step=st / ctx.scene.items_per_beat,
                protocol_mean_beat_time_s=float(bt[:protocol_beats].mean()),
                missed_items=int(samples[s]["misses"].sum()), note=note,
            )
            ok_mean, z_mean = consistent_with_mean_of(pv["mean"], bt)
            ok_gain, z_gain = (consistent_with_mean_of(pv["gain"], per_beat_gain)
                               if s != base_name else (None, math.nan))
            row.update(paper_mean_consistent=ok_mean, paper_mean_z=z_mean,
                       paper_gain_consistent=ok_gain, paper_gain_z=z_gain)
        row.update(paper_mean_beat_time_s=pv["mean"], paper_sd_s=pv["sd"], paper_gain_pct=pv["gain"],
                   paper_planning_s_per_beat=pv["st"])
        rows.append(row)
    stats_cols = ["strategy", "n_beats", "mean_beat_time_s", "sd_beat_time_s", "ci95_low_s", "ci95_high_s",
                  "gain_pct", "gain_ci95_low_pct", "gain_ci95_high_pct", "planning_s_per_beat",
                  "paper_mean_beat_time_s", "paper_sd_s", "paper_gain_pct",
                  "baseline", "belt_speed_mm_s", "mean_beat_gain_pct", "planning_s_per_step",
                  "paper_planning_s_per_beat", "protocol_mean_beat_time_s", "missed_items",
                  "paper_mean_consistent", "paper_mean_z", "paper_gain_consistent", "paper_gain_z", "note"]
    stats_df = pd.DataFrame(rows).reindex(columns=stats_cols)
    sample_df = pd.concat([
        pd.DataFrame({"strategy": s, "seed": seed + np.arange(v["beat_time_s"].size),
                      "beat_time_s": v["beat_time_s"].astype(np.float64), "missed_items": v["misses"],
                      "path_mm": v["strokes_mm"].astype(np.float64)})
        for s, v in samples.items()], ignore_index=True)
    ctx.write_csv("table2_beats.csv", protocol)
    ctx.write_csv("table2_stats.csv", stats_df)
    ctx.write_csv("table2_samples.csv", sample_df)
    return {"strategies": list(strategies), "beats": beats, "protocol_beats": protocol_beats,
            "ges_beats": ges_beats if run_ges else 0, "speed_mm_s": speed, "seed": seed,
            "ga_note": ga_note,
            "ga_config": dataclasses.asdict(ga_config) if run_ges else None,
            "mean_beat_time_s": {r["strategy"]: r["mean_beat_time_s"] for r in rows},
            "gain_pct": {r["strategy"]: r["gain_pct"] for r in rows}}


# ---------------------------------------------------------------------------------
# Table 3
# ---------------------------------------------------------------------------------
def run_table3(ctx: Context, *, seed: int = 0, beats: int = 1000, speeds=TABLE3_SPEEDS,
               strategies=TABLE3_STRATEGIES) -> dict:
    """Table 3: single-beat mean, SD and belt travel per beat at each speed.

    One vmapped program over speeds x layouts (x orders) per policy. Writes
    ``table3.csv`` and ``table3_trend.csv`` (slope of beat time over belt speed).
    """
    seed = check_seed(seed)
    beats = check_count("beats", beats, 2, 10_000_000)
    speeds = check_speeds(speeds, ctx.scene)
    strategies = check_strategies(strategies, policy_strategies())
    paper = paper_table(3)
    paper = {(r.strategy, round(r.v_conveyor_mm_s, 3)): r for r in paper.itertuples()}
    v = np.asarray(speeds)
    rows, trend = [], []
    for policy, group in _policy_groups(strategies).items():
        res = single_beats(ctx, policy, group, seed, beats, speeds)
        for s in group:
            bt = res[s]["beat_time_s"].astype(np.float64)  # (n_speeds, n)
            for j, speed in enumerate(speeds):
                m = mean_ci(bt[j])
                p = paper.get((s, round(speed, 3)))
                ok, z = consistent_with_mean_of(p.mean_beat_time_s if p else math.nan, bt[j])
                rows.append({
                    "strategy": s, "v_conveyor_mm_s": speed, "n_beats": m["n"],
                    "mean_beat_time_s": m["mean"], "sd_beat_time_s": m["sd"],
                    "ci95_low_s": m["lo"], "ci95_high_s": m["hi"],
                    "conveyor_distance_mm": speed * m["mean"],
                    "conveyor_distance_ci95_low_mm": speed * m["lo"],
                    "conveyor_distance_ci95_high_mm": speed * m["hi"],
                    "missed_items": int(res[s]["misses"][j].sum()),
                    "paper_mean_beat_time_s": p.mean_beat_time_s if p else math.nan,
                    "paper_sd_s": p.sd_beat_time_s if p else math.nan,
                    "paper_conveyor_distance_mm": p.conveyor_distance_mm if p else math.nan,
                    "paper_mean_consistent": ok, "paper_mean_z": z,
                })
            if v.size >= 2:
                # per-layout least-squares slope of beat time over belt speed (paired)
                vc = v - v.mean()
                slopes = (vc[:, None] * bt).sum(axis=0) / (vc * vc).sum()
                m = mean_ci(slopes)
                pv = [paper[(s, round(x, 3))].mean_beat_time_s for x in speeds if (s, round(x, 3)) in paper]
                pvs = [x for x in speeds if (s, round(x, 3)) in paper]
                p_slope = (float(np.polyfit(pvs, pv, 1)[0]) if len(pvs) >= 2 else math.nan)
                trend.append({"strategy": s, "slope_s_per_mm_s": m["mean"], "slope_ci95_low": m["lo"],
                              "slope_ci95_high": m["hi"], "paper_slope_s_per_mm_s": p_slope,
                              "speeds_mm_s": " ".join(f"{x:g}" for x in speeds), "n_beats": beats})
    df = pd.DataFrame(rows)
    order = {s: i for i, s in enumerate(strategies)}
    df = df.sort_values(["strategy", "v_conveyor_mm_s"], key=lambda c: c.map(order) if c.name == "strategy"
                        else c, kind="stable").reset_index(drop=True)
    ctx.write_csv("table3.csv", df)
    if trend:
        ctx.write_csv("table3_trend.csv", pd.DataFrame(trend))
    return {"strategies": list(strategies), "beats": beats, "speeds_mm_s": list(speeds), "seed": seed}


# ---------------------------------------------------------------------------------
# Table 4
# ---------------------------------------------------------------------------------
def run_table4(ctx: Context, *, seed: int = 0, seeds: int = 200, beats: int = 50,
               speeds=TABLE4_SPEEDS, strategies=TABLE4_STRATEGIES) -> dict:
    """Table 4: continuous ``beats``-beat runs of ``seeds`` streams at each speed.

    Writes ``table4.csv`` (per strategy and speed: success rate = share of streams
    with no missed item, total time over the successful ones) and ``table4_runs.csv``.
    """
    seed = check_seed(seed)
    seeds = check_count("seeds", seeds, 1, 10_000_000)
    beats = check_count("beats", beats, 1, 100_000)
    speeds = check_speeds(speeds, ctx.scene)
    strategies = check_strategies(strategies, policy_strategies())
    paper = {(r.strategy, round(r.v_conveyor_mm_s, 3)): r.total_time_50_beats_s
             for r in paper_table(4).itertuples()}
    seed_arr = seed + np.arange(seeds)
    rows, runs = [], []
    for policy, group in _policy_groups(strategies).items():
        res = continuous_runs(ctx, policy, group, seed_arr, speeds, beats)
        for s in group:
            r = res[s]
            for j, speed in enumerate(speeds):
                total = r["total_time_s"][j].astype(np.float64)
                missed = r["missed_items"][j]
                ok = missed == 0
                k = int(ok.sum())
                m = mean_ci(total[ok])
                lo, hi = wilson(k, seeds)
                p = paper.get((s, round(speed, 3)), math.nan)
                rows.append({
                    "strategy": s, "v_conveyor_mm_s": speed, "n_beats": beats, "n_seeds": seeds,
                    "n_success": k, "success_rate": k / seeds, "success_ci95_low": lo, "success_ci95_high": hi,
                    "mean_total_time_s": m["mean"], "sd_total_time_s": m["sd"],
                    "ci95_low_s": m["lo"], "ci95_high_s": m["hi"],
                    "mean_beat_time_s": m["mean"] / beats if k else math.nan,
                    "mean_missed_items": float(missed.mean()),
                    "paper_total_time_s": p,
                    "paper_success": (not math.isnan(p)) if (s, round(speed, 3)) in paper else None,
                })
                runs.append(pd.DataFrame({
                    "strategy": s, "v_conveyor_mm_s": speed, "seed": seed_arr, "n_beats": beats,
                    "total_time_s": total, "missed_items": missed,
                    "first_miss_beat": r["first_miss_beat"][j],
                    "mean_beat_time_s": r["mean_beat_time_s"][j].astype(np.float64)}))
    df = pd.DataFrame(rows)
    order = {s: i for i, s in enumerate(strategies)}
    df = df.sort_values(["strategy", "v_conveyor_mm_s"], key=lambda c: c.map(order) if c.name == "strategy"
                        else c, kind="stable").reset_index(drop=True)
    ctx.write_csv("table4.csv", df)
    ctx.write_csv("table4_runs.csv", pd.concat(runs, ignore_index=True))
    return {"strategies": list(strategies), "seeds": seeds, "beats": beats, "speeds_mm_s": list(speeds),
            "seed": seed,
            "success_rate": {f"{r['strategy']}@{r['v_conveyor_mm_s']:g}": r["success_rate"] for r in rows}}


# ---------------------------------------------------------------------------------
# matching speed
# ---------------------------------------------------------------------------------
def bisect_matching_speed(ctx: Context, policy: str, strategies, seeds, beats: int, lo: float, hi: float,
                          iters: int, bar=None) -> dict[str, dict[str, np.ndarray]]:
    """Largest belt speed with no miss over ``beats`` beats, per strategy and stream.

    A bisection with a fixed number of steps, all streams (and both orders) at once:
    each step is one vmapped sweep. Invariant: no miss at ``low``, a miss at
    ``high``; after ``iters`` steps ``high - low = (hi - lo) / 2**iters``. Streams
    that miss already at ``lo`` get NaN (status ``below_bracket``), streams that miss
    nothing at ``hi`` get ``hi`` (status ``above_bracket``).

    Returns:
        ``{strategy: {"matching_speed_mm_s", "low_mm_s", "high_mm_s", "status"}}``, (B,).
    """
    seeds = np.asarray(seeds, dtype=np.int64)
    b = seeds.size
    ns = len(strategies)
    ends = continuous_runs(ctx, policy, strategies, seeds, [lo, hi], beats,
                           name=f"match-{policy}-{beats}", progress=False)
    if bar is not None:
        bar.update(1)
    ok_lo = np.stack([ends[s]["missed_items"][0] == 0 for s in strategies])
    ok_hi = np.stack([ends[s]["missed_items"][1] == 0 for s in strategies])
    low = np.full((ns, b), lo)
    high = np.full((ns, b), hi)
    for _ in range(iters):
        mid = 0.5 * (low + high)
        res = continuous_runs(ctx, policy, strategies, seeds, mid, beats,
                              name=f"match-{policy}-{beats}", progress=False)
        ok = np.stack([res[s]["missed_items"] == 0 for s in strategies])
        low = np.where(ok, mid, low)
        high = np.where(ok, high, mid)
        if bar is not None:
            bar.update(1)
    status = np.where(~ok_lo, "below_bracket", np.where(ok_hi, "above_bracket", "ok"))
    speed = np.where(~ok_lo, np.nan, np.where(ok_hi, hi, low))
    return {s: {"matching_speed_mm_s": speed[i], "low_mm_s": low[i], "high_mm_s": high[i],
                "status": status[i]} for i, s in enumerate(strategies)}


def run_matching_speed(ctx: Context, *, seed: int = 0, seeds: int = 200, beats: int = 50,
                       bracket=(4.0, 12.0), iters: int = 10, grid_seeds: int = 16, grid_step: float = 0.1,
                       bt_beats: int = 1000, strategies=MATCHING_STRATEGIES) -> dict:
    """Matching speed per stream and strategy, its distribution, and the paper's estimates.

    Non-monotonicity: "no miss over the run" need not be monotone in the belt speed
    (a faster belt can, by luck, present items in a kinder order). The bisection
    returns a speed ``v`` with no miss at ``v`` and a miss at ``v + tol``. For the
    first ``grid_seeds`` streams the run is also evaluated on the grid ``lo, lo +
    grid_step, ..., hi``; the per-seed CSV then says whether the no-miss speeds form
    one interval ``[lo, v_first_miss)`` (monotone) and the summary compares the
    bisection with the grid's first miss.

    Writes ``matching_speed.csv`` (per stream), ``matching_speed_summary.csv`` and
    ``matching_speed_grid.csv`` (the grid runs). ``L_beat / BT`` uses the single-beat
    mean at 7 mm/s over ``bt_beats`` beats (the same sample as Table 2's).
    """
    seed = check_seed(seed)
    seeds = check_count("seeds", seeds, 1, 10_000_000)
    beats = check_count("beats", beats, 1, 100_000)
    iters = check_count("iters", iters, 1, 60)
    grid_seeds = check_count("grid_seeds", grid_seeds, 0, seeds)
    bt_beats = check_count("bt_beats", bt_beats, 2, 10_000_000)
    if len(bracket) != 2:
        raise ValueError(f"bracket must be two speeds LO HI, got {bracket!r}")
    lo, hi = check_speeds(bracket, ctx.scene, "bracket")
    if not lo < hi:
        raise ValueError(f"bracket must satisfy LO < HI, got {lo} >= {hi}")
    if not (math.isfinite(grid_step) and 0 < grid_step <= hi - lo):
        raise ValueError(f"grid_step must be in (0, {hi - lo}] mm/s, got {grid_step}")
    strategies = check_strategies(strategies, policy_strategies())
    tol = (hi - lo) / 2**iters
    seed_arr = seed + np.arange(seeds)
    groups = _policy_groups(strategies)

    from tqdm import tqdm

    bar = tqdm(total=len(groups) * (iters + 1), desc="matching-speed bisection", unit="step",
               disable=not ctx.progress, file=sys.stderr, leave=False)
    found: dict[str, dict[str, np.ndarray]] = {}
    try:
        for policy, group in groups.items():
            found.update(bisect_matching_speed(ctx, policy, group, seed_arr, beats, lo, hi, iters, bar))
    finally:
        bar.close()

    # monotonicity check on a grid for the first grid_seeds streams
    grid = np.round(np.arange(lo, hi + 0.5 * grid_step, grid_step), 10)
    grid = grid[grid <= hi + 1e-9]
    grid_rows = []
    grid_info: dict[str, dict[str, np.ndarray]] = {}
    if grid_seeds:
        for policy, group in groups.items():
            res = continuous_runs(ctx, policy, group, seed_arr[:grid_seeds], grid, beats,
                                  name=f"match-grid-{policy}-{beats}")
            for s in group:
                ok = res[s]["missed_items"] == 0  # (n_grid, grid_seeds)
                first_miss = np.array([grid[np.argmax(~ok[:, i])] if (~ok[:, i]).any() else np.nan
                                       for i in range(grid_seeds)])
                last_ok = np.array([grid[ok[:, i]].max() if ok[:, i].any() else np.nan
                                    for i in range(grid_seeds)])
                # monotone: ok on a prefix of the grid, a miss on the rest
                monotone = np.array([not np.any(np.diff(ok[:, i].astype(int)) > 0) for i in range(grid_seeds)])
                grid_info[s] = {"first_miss": first_miss, "last_ok": last_ok, "monotone": monotone}
                for j, v in enumerate(grid):
                    grid_rows.append(pd.DataFrame({
                        "strategy": s, "seed": seed_arr[:grid_seeds], "v_conveyor_mm_s": v, "n_beats": beats,
                        "missed_items": res[s]["missed_items"][j],
                        "total_time_s": res[s]["total_time_s"][j].astype(np.float64)}))

    # L_beat / BT from single beats at 7 mm/s (Table 2's sample: cache hit after table2)
    bt7: dict[str, dict[str, float]] = {}
    for policy, group in groups.items():
        res = single_beats(ctx, policy, group, seed, bt_beats, [7.0])
        for s in group:
            bt7[s] = mean_ci(res[s]["beat_time_s"][0].astype(np.float64))
    paper2 = paper_table2_stats()
    paper4 = paper_table(4)
    L = ctx.scene.beat_length_mm

    per_seed, summary = [], []
    for s in strategies:
        f = found[s]
        d = pd.DataFrame({"strategy": s, "seed": seed_arr, "n_beats": beats,
                          "matching_speed_mm_s": f["matching_speed_mm_s"], "status": f["status"],
                          "no_miss_at_mm_s": f["low_mm_s"], "miss_at_mm_s": f["high_mm_s"],
                          "tolerance_mm_s": tol, "bracket_low_mm_s": lo, "bracket_high_mm_s": hi})
        for col in ("grid_first_miss_mm_s", "grid_last_ok_mm_s", "grid_monotone"):
            d[col] = pd.Series([pd.NA] * seeds, dtype="object")
        if s in grid_info:
            g = grid_info[s]
            d.loc[: grid_seeds - 1, "grid_first_miss_mm_s"] = g["first_miss"]
            d.loc[: grid_seeds - 1, "grid_last_ok_mm_s"] = g["last_ok"]
            d.loc[: grid_seeds - 1, "grid_monotone"] = g["monotone"]
        per_seed.append(d)
        v = f["matching_speed_mm_s"][f["status"] == "ok"]
        m = mean_ci(v)
        q = np.quantile(v, [0.05, 0.25, 0.5, 0.75, 0.95]) if v.size else [math.nan] * 5
        p4 = paper4[paper4.strategy == s]
        succ = p4[p4.total_time_50_beats_s.notna()].v_conveyor_mm_s
        fail = p4[p4.total_time_50_beats_s.isna()].v_conveyor_mm_s
        bt = bt7[s]
        row = {
            "strategy": s, "n_seeds": seeds, "n_beats": beats, "n_ok": int(v.size),
            "n_below_bracket": int((f["status"] == "below_bracket").sum()),
            "n_above_bracket": int((f["status"] == "above_bracket").sum()),
            "mean_matching_speed_mm_s": m["mean"], "sd_matching_speed_mm_s": m["sd"],
            "ci95_low_mm_s": m["lo"], "ci95_high_mm_s": m["hi"],
            "q05_mm_s": q[0], "q25_mm_s": q[1], "median_mm_s": q[2], "q75_mm_s": q[3], "q95_mm_s": q[4],
            "min_mm_s": float(v.min()) if v.size else math.nan, "max_mm_s": float(v.max()) if v.size else math.nan,
            "tolerance_mm_s": tol,
            "bt_7mm_s_s": bt["mean"], "bt_n_beats": bt["n"],
            "estimate_l_over_bt_mm_s": L / bt["mean"],
            "estimate_l_over_bt_ci95_low_mm_s": L / bt["hi"], "estimate_l_over_bt_ci95_high_mm_s": L / bt["lo"],
            "paper_matching_speed_mm_s": PAPER_MATCHING_SPEED.get(s, math.nan),
            "paper_bt_7mm_s_s": paper2.get(s, {}).get("mean", math.nan),
            "paper_l_over_bt_mm_s": L / paper2[s]["mean"] if s in paper2 else math.nan,
            "paper_table4_last_success_mm_s": float(succ.max()) if len(succ) else math.nan,
            "paper_table4_first_failure_mm_s": float(fail[fail > (succ.max() if len(succ) else -1)].min())
            if len(fail) else math.nan,
        }
        if s in grid_info:
            g = grid_info[s]
            bis = f["matching_speed_mm_s"][:grid_seeds]
            okm = np.isfinite(bis) & np.isfinite(g["first_miss"])
            row.update(grid_n_seeds=grid_seeds, grid_step_mm_s=grid_step,
                       grid_monotone_fraction=float(g["monotone"].mean()),
                       grid_mean_first_miss_mm_s=float(np.nanmean(g["first_miss"])) if np.isfinite(g["first_miss"]).any() else math.nan,
                       grid_max_abs_diff_bisection_mm_s=float(np.max(np.abs(bis[okm] - g["first_miss"][okm])))
                       if okm.any() else math.nan)
        summary.append(row)
    ctx.write_csv("matching_speed.csv", pd.concat(per_seed, ignore_index=True))
    ctx.write_csv("matching_speed_summary.csv", pd.DataFrame(summary))
    if grid_rows:
        ctx.write_csv("matching_speed_grid.csv", pd.concat(grid_rows, ignore_index=True))
    return {"strategies": list(strategies), "seeds": seeds, "beats": beats, "bracket_mm_s": [lo, hi],
            "iters": iters, "tolerance_mm_s": tol, "grid_seeds": grid_seeds, "grid_step_mm_s": grid_step,
            "seed": seed,
            "median_matching_speed_mm_s": {r["strategy"]: r["median_mm_s"] for r in summary}}
