"""Test configuration: float64 JAX, one compilation cache per session and a fast,
reproducible Hypothesis profile.

x64 is switched on at import, before any test module builds an array, so every
test may ask for float64 explicitly (``make_params(..., dtype=np.float64)``);
code that does not pass a dtype still gets its own default.

Compiled programs go to a persistent compilation cache in a temporary folder made
for the session (removed at its end). The pytest-xdist workers and the subprocesses
that tests start inherit its path (``JAX_COMPILATION_CACHE_DIR``), so a program
that one process has compiled is loaded, not compiled again, by the others.
"""

from __future__ import annotations

import functools
import os
import shutil
import tempfile

import jax
import numpy as np
import pytest
from hypothesis import HealthCheck, settings

jax.config.update("jax_enable_x64", True)

# the first process of the session (the only one, or xdist's controller, whose
# workers start later) makes the cache folder; every later process inherits it
_OWN_CACHE = None
if "JAX_COMPILATION_CACHE_DIR" not in os.environ:
    _OWN_CACHE = tempfile.mkdtemp(prefix="deltasort-tests-jax-cache-")
    os.environ["JAX_COMPILATION_CACHE_DIR"] = _OWN_CACHE
    os.environ["JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS"] = "0"  # small programs repeat across files too
jax.config.update("jax_compilation_cache_dir", os.environ["JAX_COMPILATION_CACHE_DIR"])
jax.config.update("jax_persistent_cache_min_compile_time_secs",
                  float(os.environ.get("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "1")))

from deltasort_jax.baselines.physics import bow_length_scalar, move_time_scalar  # noqa: E402
from deltasort_jax.engine.simulate import simulate_run  # noqa: E402
from deltasort_jax.model.scene import Params  # noqa: E402  (after x64 is on)

# JAX's own test profile: derandomized (same examples every run), no deadline (the
# first example of a test pays for compilation); few examples keep the suite fast.
settings.register_profile(
    "deltasort",
    derandomize=True,
    deadline=None,
    max_examples=12,
    print_blob=True,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
)
settings.load_profile("deltasort")


def pytest_unconfigure(config):
    if _OWN_CACHE is not None:
        shutil.rmtree(_OWN_CACHE, ignore_errors=True)


# ---------------------------------------------------------------------------------
# scheduling on the pytest-xdist workers (``-n 2 --dist loadgroup``, pyproject.toml)
# ---------------------------------------------------------------------------------
# a test file runs on one worker (its module fixtures are built once); files that
# compile the same programs run on the same worker (the compiled programs stay in
# memory), e.g. the engine batches of tests/conftest.py's ``engine`` fixture
GROUPS = {
    "test_simulate.py": "engine", "test_reference.py": "engine", "test_numpy_batch.py": "engine",
    "test_reproduce.py": "sweeps", "test_tables.py": "sweeps",
}
# the longest groups first (about 80, 50, 30, 30, 25, 20 s on 2 busy cores), the short
# files after them in file order, so that no worker is left alone with a long one
FIRST = ("test_distributed.py", "engine", "test_line.py", "test_line_studies.py", "test_frontend.py", "test_ga.py", "test_planners_lookahead.py",
         "test_sweeps.py", "sweeps", "test_vision_study.py", "test_figures.py", "test_bench_baselines.py",
         "test_parallel.py", "test_vision_filter.py", "test_ga_pointer.py", "test_trajectory.py", "test_plugins.py",
         "test_motion.py", "test_lambda_search.py")


def pytest_collection_modifyitems(config, items):
    group = {item: GROUPS.get(item.path.name, item.path.name) for item in items}
    rank = {name: i for i, name in enumerate(FIRST)}
    items.sort(key=lambda item: rank.get(group[item], len(FIRST)))  # stable: file order kept otherwise
    if config.pluginmanager.hasplugin("xdist"):
        for item in items:
            item.add_marker(pytest.mark.xdist_group(group[item]))


# ---------------------------------------------------------------------------------
# invariants of a simulated run, shared by the engine and the reference tests
# ---------------------------------------------------------------------------------
def _move_time(d, p):
    """(S(d), T(S(d))) in plain float64, from the baselines' closed forms (independent
    of the engine's)."""
    path = bow_length_scalar(d, float(p.h_mm), float(p.corner_radius_mm))
    return path, move_time_scalar(path, float(p.v_max_mm_s), float(p.a_max_mm_s2))


def run_arrays(res):
    """Normalise a BeatResult (K leading) or a ReferenceRun to a dict of (K, ...) arrays."""
    ev = getattr(res, "events", res)
    names = ("item", "t_start", "t_pick", "pick_xy", "t_place", "place_xy", "pick_path", "place_path")
    out = {n: np.asarray(getattr(ev, n)) for n in names}
    for n in ("lost_t", "t_begin_s", "t_end_s", "beat_time_s", "misses", "robot_xy"):
        out[n] = np.asarray(getattr(res, n))
    return out


def check_run_invariants(res, layout, params, mode, scene, tol=1e-7):
    """Assert the physical and bookkeeping invariants of one run (K beats of N items).

    Args:
        res: BeatResult (leading K) or ReferenceRun.
        layout: (K, N, 2) items at t = 0; params: unbatched float64 Params.
    """
    r = run_arrays(res)
    layout = np.asarray(layout, dtype=np.float64)
    k, n, _ = layout.shape
    v = float(params.belt_speed_mm_s)
    slots = np.asarray(params.slots_mm, dtype=np.float64)
    pick_dwell, place_dwell = float(params.pick_dwell_s), float(params.place_dwell_s)
    robot = np.asarray(params.start_xy_mm, dtype=np.float64)
    for b in range(k):
        x0, y0 = layout[b, :, 0], layout[b, :, 1]
        item = r["item"][b]
        filled = item >= 0
        placed = item[filled]
        # each item placed at most once, each slot holds at most one item and sits
        # at its slot coordinates; empty slots carry NaN
        assert len(np.unique(placed)) == len(placed)
        np.testing.assert_array_equal(r["place_xy"][b][filled], slots[filled])
        for name in ("t_start", "t_pick", "t_place", "pick_path", "place_path"):
            assert np.all(np.isnan(r[name][b][~filled]))
        lost = np.isfinite(r["lost_t"][b])
        # every item ends placed xor lost: taken + lost = N
        assert not lost[placed].any()
        assert len(placed) + lost.sum() == n
        assert r["misses"][b] == lost.sum()
        t_begin = r["t_begin_s"][b]
        if mode == "single":
            assert t_begin == 0.0
            robot = np.asarray(params.start_xy_mm, dtype=np.float64)
        elif b > 0:
            assert t_begin == r["t_end_s"][b - 1]
        t_free = t_begin
        for i in np.flatnonzero(filled):
            j = item[i]
            ts, tp, tl = r["t_start"][b][i], r["t_pick"][b][i], r["t_place"][b][i]
            pick = r["pick_xy"][b][i]
            assert t_free - tol <= ts <= tp <= tl
            # the gripper meets the item where it truly is at t_pick, inside the workspace
            np.testing.assert_allclose(pick, [x0[j] - v * tp, y0[j]], atol=tol * max(1.0, abs(v) * tp))
            assert scene.x_min_mm < pick[0] <= scene.x_max_mm + tol
            assert scene.y_min_mm <= pick[1] <= scene.y_max_mm
            # move durations follow the motion law (eq. 9 for the pick move)
            s1, t1 = _move_time(float(np.hypot(*(pick - robot))), params)
            s2, t2 = _move_time(float(np.hypot(*(slots[i] - pick))), params)
            assert tp - ts == pytest.approx(t1, abs=1e-7)
            assert tl - tp == pytest.approx(pick_dwell + t2, abs=1e-7)
            assert r["pick_path"][b][i] == pytest.approx(s1, abs=1e-6)
            assert r["place_path"][b][i] == pytest.approx(s2, abs=1e-6)
            t_free = tl + place_dwell
            robot = slots[i]
        # the beat ends when its last place dwell ends
        assert r["t_end_s"][b] == pytest.approx(t_free, abs=tol)
        assert r["beat_time_s"][b] == pytest.approx(r["t_end_s"][b] - t_begin, abs=tol)
        np.testing.assert_allclose(r["robot_xy"][b], robot, atol=tol)
        # a lost item is lost by the end of the beat: when it crossed x_min or could
        # no longer be met, or, left over, at the beat's end
        for j in np.flatnonzero(lost):
            lt = r["lost_t"][b][j]
            assert lt <= r["t_end_s"][b] + tol
            if v > 0 and not abs(lt - r["t_end_s"][b]) <= tol:
                assert lt <= (x0[j] - scene.x_min_mm) / v + tol


@pytest.fixture(scope="session")
def check_invariants():
    return check_run_invariants


# ---------------------------------------------------------------------------------
# one jitted, vmapped engine call shared by the test modules, so that each
# (policy, mode, batch shape) compiles once per session
# ---------------------------------------------------------------------------------
@functools.partial(jax.jit, static_argnames=("policy", "mode"))
def _engine_batch(layouts, params, priority, *, policy, mode):
    """(B, K, N, 2) layouts, Params with a leading B axis, (B, K, N) priorities."""
    return jax.vmap(lambda lay, p, pr: simulate_run(lay, p, policy, mode, pr))(layouts, params, priority)


def stack_params(plist):
    """Stack unbatched Params into Params with a leading batch axis."""
    return Params(*[np.stack(f) for f in zip(*plist, strict=True)])


def params_row(params, i):
    """Row i of batched Params."""
    return Params(*[np.asarray(f)[i] for f in params])


class Engine:
    """Test helpers around the engine (a fixture, so no test imports conftest)."""

    batch = staticmethod(_engine_batch)
    stack_params = staticmethod(stack_params)
    params_row = staticmethod(params_row)

    @staticmethod
    def run_row(res, i):
        return jax.tree.map(lambda a: np.asarray(a)[i], res)


@pytest.fixture(scope="session")
def engine():
    return Engine
