"""Sweeps: chunked resumable loop, cache keys, layouts from seeds, kill-and-resume,
device-count independence, and the GRS-NC = GRS(lambda = 0) identity they rely on."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import textwrap
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from deltasort_jax import files
from deltasort_jax.engine.simulate import simulate_run_jit
from deltasort_jax.model.layouts import random_beats
from deltasort_jax.model.scene import Scene, make_params
from deltasort_jax.runtime import sweeps

REPO = Path(__file__).resolve().parents[1]


def _counting_compute(calls):
    def compute(lo, hi):
        calls.append((lo, hi))
        idx = np.arange(lo, hi)
        return {"sq": idx.astype(np.float64) ** 2, "pair": np.stack([idx, -idx], axis=1)}

    return compute


# ---------------------------------------------------------------------------------
def test_run_chunked__concatenates_chunks_in_order_and_reuses_finished_ones(tmp_path):
    calls = []
    out = sweeps.run_chunked("sq", 23, 5, _counting_compute(calls), config={"a": 1}, cache_dir=tmp_path)
    np.testing.assert_array_equal(out["sq"], np.arange(23.0) ** 2)
    assert out["pair"].shape == (23, 2)
    assert calls == [(0, 5), (5, 10), (10, 15), (15, 20), (20, 23)]
    (folder,) = [p for p in tmp_path.iterdir() if p.is_dir()]
    assert sorted(p.name for p in folder.glob("chunk_*.npz")) == [f"chunk_{k:05d}.npz" for k in range(5)]
    assert json.loads((folder / "meta.json").read_text())["config"]["n"] == 23
    assert (tmp_path / ".gitignore").read_text() == "*\n"

    # all cached: nothing recomputed; one chunk lost (or corrupt): only it is recomputed
    calls.clear()
    again = sweeps.run_chunked("sq", 23, 5, _counting_compute(calls), config={"a": 1}, cache_dir=tmp_path)
    assert calls == []
    np.testing.assert_array_equal(again["sq"], out["sq"])
    (folder / "chunk_00002.npz").unlink()
    (folder / "chunk_00004.npz").write_bytes(b"not an npz")
    (folder / ".chunk_00003.npz.abc.tmp").write_bytes(b"half-written")  # a killed writer's leftover
    again = sweeps.run_chunked("sq", 23, 5, _counting_compute(calls), config={"a": 1}, cache_dir=tmp_path)
    assert calls == [(10, 15), (20, 23)]
    np.testing.assert_array_equal(again["pair"], out["pair"])


def test_run_chunked__other_config_or_inputs_use_another_cache(tmp_path):
    calls = []
    seeds = np.arange(4)
    sweeps.run_chunked("x", 4, 2, _counting_compute(calls), config={"v": 7.0},
                       key_arrays={"seeds": seeds}, cache_dir=tmp_path)
    sweeps.run_chunked("x", 4, 2, _counting_compute(calls), config={"v": 7.5},
                       key_arrays={"seeds": seeds}, cache_dir=tmp_path)
    sweeps.run_chunked("x", 4, 2, _counting_compute(calls), config={"v": 7.0},
                       key_arrays={"seeds": seeds + 1}, cache_dir=tmp_path)
    assert len(calls) == 6
    assert len([p for p in tmp_path.iterdir() if p.is_dir()]) == 3
    k = sweeps.cache_key("x", {"v": 7.0}, {"seeds": seeds})
    assert k == sweeps.cache_key("x", {"v": 7.0}, {"seeds": seeds.copy()})
    assert k != sweeps.cache_key("x", {"v": 7.0}, {"seeds": seeds.astype(np.int32)})


def test_run_chunked__rejects_bad_sizes_and_wrong_shaped_chunks(tmp_path):
    with pytest.raises(ValueError, match="n must be"):
        sweeps.run_chunked("x", 0, 2, _counting_compute([]))
    with pytest.raises(ValueError, match="chunk_size must be"):
        sweeps.run_chunked("x", 3, 0, _counting_compute([]))
    with pytest.raises(ValueError, match="shape"):
        sweeps.run_chunked("x", 3, 2, lambda lo, hi: {"a": np.zeros(hi - lo + 1)})


def test_atomic_write__keeps_the_old_file_when_the_writer_fails(tmp_path):
    path = tmp_path / "t.txt"
    files.atomic_write_text(path, "old\n")

    def boom(fh):
        fh.write("partial")
        raise RuntimeError("crash")

    with pytest.raises(RuntimeError):
        files.atomic_write(path, boom, mode="w")
    assert path.read_text() == "old\n"
    assert [p.name for p in tmp_path.iterdir()] == ["t.txt"]


def test_beats_for_seeds__equals_random_beats_of_each_seed():
    scene = Scene()
    seeds = [0, 3, 41, 2**30]
    for stream, k in ((False, 1), (True, 3)):
        got = sweeps.beats_for_seeds(seeds, scene, k, stream, np.float32)
        for i, s in enumerate(seeds):
            want = np.asarray(random_beats(jax.random.PRNGKey(s), scene, k, stream, jnp.float32))
            np.testing.assert_array_equal(got[i], want)


def test_greedy_with_lambda_zero__equals_greedy_nc_bit_for_bit():
    """Policy greedy_nc declares same_as = (greedy, 0): sweeps run GRS-NC as GRS with lambda = 0."""
    scene = Scene()
    layout = sweeps.beats_for_seeds([5], scene, 4, True, np.float32)[0]
    for speed in (7.5, 9.5):  # 9.5 mm/s: a backlog, items reach x < 0 and some are lost
        p0 = make_params(scene, "top_to_bottom", speed, lam=0.0, dtype=np.float32)
        a = simulate_run_jit(layout, p0, policy="greedy", mode="continuous")
        b = simulate_run_jit(layout, p0, policy="greedy_nc", mode="continuous")
        np.testing.assert_array_equal(np.asarray(a.events.item), np.asarray(b.events.item))
        np.testing.assert_array_equal(np.asarray(a.t_end_s), np.asarray(b.t_end_s))
    # and lambda > 0 does change a continuous run with a backlog (the identity is not vacuous)
    p1 = make_params(scene, "top_to_bottom", 9.5, lam=1000.0, dtype=np.float32)
    c = simulate_run_jit(layout, p1, policy="greedy", mode="continuous")
    assert not np.array_equal(np.asarray(c.events.item), np.asarray(a.events.item))


# ---------------------------------------------------------------------------------
# subprocesses: a real SIGKILL, and 4 host devices
# ---------------------------------------------------------------------------------
_KILL_CHILD = textwrap.dedent("""
    import sys
    import numpy as np
    from deltasort_jax.runtime import sweeps
    from deltasort_jax.model.scene import Scene

    cache, out, fresh = sys.argv[1], sys.argv[2], sys.argv[3] == "1"
    scene = Scene()
    design = sweeps.Design(np.arange(120), np.linspace(7.0, 16.0, 120), np.arange(120) % 2, 100.0)
    draw = sweeps.beats_for_seeds

    def noisy(*a, **k):  # one line per chunk started
        print("chunk", flush=True)
        return draw(*a, **k)

    sweeps.beats_for_seeds = noisy
    run = lambda c: sweeps.simulate_design("killtest", scene, "greedy", "continuous", 4, design,
                                           chunk_size=4, cache_dir=c)
    res = run(cache)
    if fresh:  # the same sweep, uninterrupted and without any cache
        ref = run(None)
        np.savez(out + ".fresh.npz", **ref)
    np.savez(out, **res)
""")


def _env(**extra):
    env = dict(os.environ)
    env.pop("XLA_FLAGS", None)
    env["PYTHONPATH"] = str(REPO) + os.pathsep + env.get("PYTHONPATH", "")
    env.update(extra)
    return env


def test_sweep__killed_with_sigkill_resumes_to_bit_identical_results(tmp_path):
    cache = tmp_path / "cache"
    child = [sys.executable, "-c", _KILL_CHILD, str(cache), str(tmp_path / "out.npz")]
    proc = subprocess.Popen(child + ["0"], stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True,
                            env=_env())
    started = 0
    for line in proc.stdout:
        started += line.startswith("chunk")
        if started == 6:  # chunks 0-4 are finished (written before chunk 5 starts)
            os.kill(proc.pid, signal.SIGKILL)
            break
    proc.wait(timeout=60)
    assert proc.returncode == -signal.SIGKILL
    (folder,) = [p for p in cache.iterdir() if p.is_dir()]
    done = len(list(folder.glob("chunk_*.npz")))
    assert 5 <= done < 30
    assert not (tmp_path / "out.npz").exists()

    rerun = subprocess.run(child + ["1"], capture_output=True, text=True, env=_env(), timeout=300)
    assert rerun.returncode == 0, rerun.stderr
    computed = rerun.stdout.count("chunk") - 30  # the fresh run draws all 30 chunks
    assert computed == 30 - done  # only the missing chunks were computed
    resumed = np.load(tmp_path / "out.npz")
    fresh = np.load(tmp_path / "out.npz.fresh.npz")
    assert sorted(resumed.files) == sorted(fresh.files) == sorted(
        ["total_time_s", "missed_items", "mean_beat_time_s", "first_miss_beat"])
    for f in fresh.files:
        np.testing.assert_array_equal(resumed[f], fresh[f])
    assert resumed["missed_items"].max() > 0 and resumed["missed_items"].min() == 0  # a non-trivial sweep


_DEVICES_CHILD = textwrap.dedent("""
    import sys
    from deltasort_jax.runtime.parallel import set_host_devices
    set_host_devices(4)
    import jax
    import numpy as np
    from deltasort_jax.studies.context import Context
    from deltasort_jax.studies.runs import continuous_runs, single_beats

    assert len(jax.devices()) == 4, jax.devices()
    out = {}
    for d in (1, 4):
        ctx = Context(devices=d, cache_dir=None, progress=False, chunk_single=8, chunk_continuous=8)
        single = single_beats(ctx, "greedy", ["GRS1", "GRS2NC"], 0, 10, [7.0, 8.0])
        cont = continuous_runs(ctx, "fs", ["FS1", "FS2"], np.arange(5), [7.5, 16.0], 4)
        for s, r in list(single.items()) + list(cont.items()):
            for f, v in r.items():
                out[f"{d}/{s}/{f}"] = v
    np.savez(sys.argv[1], **out)
""")


def test_sweep__four_host_devices_give_the_same_results_as_one(tmp_path):
    path = tmp_path / "dev.npz"
    res = subprocess.run([sys.executable, "-c", _DEVICES_CHILD, str(path)], capture_output=True, text=True,
                         env=_env(), timeout=300)
    assert res.returncode == 0, res.stderr
    z = np.load(path)
    keys = sorted(k[2:] for k in z.files if k.startswith("1/"))
    assert len(keys) == 3 * 2 + 4 * 2
    for k in keys:
        np.testing.assert_array_equal(z["1/" + k], z["4/" + k])
    assert z["1/FS1/missed_items"].max() > 0  # 16 mm/s misses: both branches are exercised
