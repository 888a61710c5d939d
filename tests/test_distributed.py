"""Several processes on JAX's multi-controller runtime (``jax.distributed``), on this
machine: two local processes on 127.0.0.1 (a free port), one CPU device each.

One child script runs three ``deltasort`` commands in one process (``cli.main.main``
three times, as a user's script may): a small ``table4``, a small ``matching-speed``,
and a longer ``table4`` (16 chunks) into ``resumable/``. It runs once on one process
(the reference) and once on two, where process 1 kills itself with SIGKILL when the
third sweep starts its chunk :data:`KILL_AT`. The tests check:

* the first two commands write the same files on two processes as on one, byte for
  byte, and the same chunk cache;
* the kill stops process 0 with one ``deltasort: error:`` line (exit 1) in bounded
  time, and one process, rerun, computes only the missing chunks and writes the
  reference's files;
* bad multi-process options are refused before JAX starts (exit 2), and a
  coordinator that never answers gives a clear error after the timeout.

The subprocesses inherit the session's compilation cache (``JAX_COMPILATION_CACHE_DIR``
of ``tests/conftest.py``; the commands take ``--no-jax-cache`` so that it applies), so
what one run compiled the next one loads.
"""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import jax
import pytest

from deltasort_jax.cli.main import main
from deltasort_jax.runtime import distributed

REPO = Path(__file__).resolve().parents[1]
PEER_TIMEOUT_S = 10  # the watchdog's silence bound in these tests (default 20 s)
COMMON = ["--seeds", "4", "--beats", "6", "--strategies", "GRS1", "GRS2", "--no-progress", "--no-jax-cache"]
TABLE4 = ["table4", *COMMON, "--speeds", "7", "8"]
MATCHING = ["matching-speed", *COMMON, "--iters", "3", "--grid-seeds", "1", "--grid-step", "4", "--bt-beats", "4"]
RESUMABLE = ["table4", *COMMON, "--speeds", "7", "8", "--seeds", "8"]  # 8 x 2 x 2 = 32 runs
# chunks of 2 on one process, of 4 (2 + 2) on two: each of the two runs the reference's
# programs (loaded from the compilation cache, not compiled again); the resumable sweep
# has 8 chunks of 4, and process 1 dies when chunk KILL_AT starts
CHUNK_ONE, CHUNK_TWO = 2, 4
N_CHUNKS, KILL_AT = 8, 3

# argv: OUT PLUGIN CHUNK [cluster options]; the three commands, then exit with the last one's code
_CHILD = textwrap.dedent(f"""
    import sys
    from deltasort_jax.cli.main import main

    out, plugin, chunk, cluster = sys.argv[1], sys.argv[2], sys.argv[3], sys.argv[4:]
    common = ["--devices", "1", *cluster]
    size = ["--chunk-size", chunk]
    assert main([*common, *{TABLE4!r}, *size, "--out", out]) == 0
    assert main([*common, *{MATCHING!r}, *size, "--out", out]) == 0
    sys.exit(main([*common, "--plugin", plugin, *{RESUMABLE!r}, *size, "--out", out + "/resumable"]))
""")
# a plugin that announces every chunk a sweep starts; with $KILL_AT it SIGKILLs its
# process when that chunk starts (after writing the time into $KILL_AT_FILE)
_PLUGIN = textwrap.dedent("""
    import os
    import signal
    import time
    from deltasort_jax.runtime import sweeps

    _draw = sweeps.beats_for_seeds
    _started = [0]

    def _announced(*args, **kwargs):
        print("chunk", flush=True)
        if os.environ.get("KILL_AT") and _started[0] == int(os.environ["KILL_AT"]):
            with open(os.environ["KILL_AT_FILE"], "w") as fh:
                fh.write(repr(time.time()))
            os.kill(os.getpid(), signal.SIGKILL)
        _started[0] += 1
        return _draw(*args, **kwargs)

    sweeps.beats_for_seeds = _announced
""")


def _env(**extra) -> dict:
    env = dict(os.environ)  # JAX_COMPILATION_CACHE_DIR of the session included
    for name in ("XLA_FLAGS", "DELTASORT_DEVICES", distributed.ENV_COORDINATOR, distributed.ENV_NUM_PROCESSES,
                 distributed.ENV_PROCESS_ID, distributed.ENV_DISTRIBUTED):
        env.pop(name, None)
    env["PYTHONPATH"] = str(REPO) + os.pathsep + env.get("PYTHONPATH", "")
    env[distributed.ENV_PEER_TIMEOUT] = str(PEER_TIMEOUT_S)
    env.update(extra)
    return env


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _cli(*args) -> list[str]:
    return [sys.executable, "-m", "deltasort_jax", "--devices", "1", *args]


def _cluster(port: int, i: int, n: int = 2) -> list[str]:
    return ["--coordinator", f"127.0.0.1:{port}", "--num-processes", str(n), "--process-id", str(i)]


def _outputs(folder: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in sorted(folder.glob("*.csv"))}


def _chunk_folders(out: Path) -> list[str]:
    return sorted(p.name for p in (out / ".cache").iterdir() if p.is_dir())


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """The child on one process (``one``) and on two, process 1 killed (``two``)."""
    root = tmp_path_factory.mktemp("distributed")
    plugin = root / "chunks.py"
    plugin.write_text(_PLUGIN)
    def child(out, chunk, *cluster):
        return [sys.executable, "-c", _CHILD, str(out), str(plugin), str(chunk), *cluster]

    one = subprocess.run(child(root / "one", CHUNK_ONE), capture_output=True, text=True, env=_env(), timeout=120)
    assert one.returncode == 0, one.stderr
    port, stamp = _free_port(), root / "killed.time"
    p0 = subprocess.Popen(child(root / "two", CHUNK_TWO, *_cluster(port, 0)), stdout=subprocess.PIPE,
                          stderr=subprocess.PIPE, text=True, env=_env())
    p1 = subprocess.Popen(child(root / "two", CHUNK_TWO, *_cluster(port, 1)), stdout=subprocess.DEVNULL,
                          stderr=subprocess.PIPE, text=True, env=_env(KILL_AT=str(KILL_AT), KILL_AT_FILE=str(stamp)))
    try:
        out0, err0 = p0.communicate(timeout=150)
        stopped = time.time()
        _, err1 = p1.communicate(timeout=30)
    finally:
        for p in (p0, p1):
            if p.poll() is None:
                p.kill()
                p.wait()
    return {"root": root, "plugin": plugin, "one": root / "one", "two": root / "two", "rc": (p0.returncode, p1.returncode),
            "out0": out0, "err0": err0, "err1": err1,
            "lag_s": stopped - float(stamp.read_text()) if stamp.exists() else None}


def test_two_processes__table4_and_matching_speed_equal_one_process(runs):
    one, two = runs["one"], runs["two"]
    assert runs["rc"][1] == -signal.SIGKILL, runs["err1"]  # it got to the third command
    ref, got = _outputs(one), _outputs(two)
    assert sorted(got) == sorted(ref) == sorted(["table4.csv", "table4_runs.csv", "matching_speed.csv",
                                                 "matching_speed_summary.csv", "matching_speed_grid.csv"])
    for name in ref:
        assert got[name] == ref[name], name  # float32, byte for byte
    # the same sweeps, cached (by process 0) in chunks of 4 beside the reference's chunks of 2
    assert len(_chunk_folders(two)) == len(_chunk_folders(one)) >= 3


def test_two_processes__a_killed_process_stops_the_other_clearly_and_one_process_resumes(runs):
    p0, p1 = runs["rc"]
    err = runs["err0"]
    assert p1 == -signal.SIGKILL
    assert p0 == distributed.EXIT_LOST, err
    (line,) = [x for x in err.splitlines() if x.startswith("deltasort: error:")]
    assert "lost contact" in line or "stopped responding" in line, err
    assert "rerun the same command" in line and "Traceback" not in err
    assert runs["lag_s"] is not None and runs["lag_s"] < PEER_TIMEOUT_S + 5  # bounded, no hang
    out = runs["two"] / "resumable"
    assert not (out / "table4.csv").exists()
    (folder,) = [p for p in (out / ".cache").iterdir() if p.is_dir()]
    finished = {p: p.stat().st_mtime_ns for p in folder.glob("chunk_*.npz")}
    assert len(finished) == KILL_AT  # every chunk before the kill, written by process 0 alone

    # one process, the same command: only the missing chunks are computed
    rerun = subprocess.run(_cli("--plugin", str(runs["plugin"]), *RESUMABLE, "--chunk-size", str(CHUNK_TWO),
                                "--out", str(out)),
                           capture_output=True, text=True, env=_env(), timeout=120)
    assert rerun.returncode == 0, rerun.stderr
    assert rerun.stdout.count("chunk") == N_CHUNKS - KILL_AT
    assert {p: p.stat().st_mtime_ns for p in finished} == finished  # reused, not rewritten
    ref = _outputs(runs["one"] / "resumable")
    assert sorted(ref) == ["table4.csv", "table4_runs.csv"]
    assert _outputs(out) == ref


# ---------------------------------------------------------------------------------
# bad options: refused before JAX starts
# ---------------------------------------------------------------------------------
@pytest.mark.parametrize("argv, env, message", [
    (["--coordinator", "localhost", "--num-processes", "2", "--process-id", "0"], {}, "--coordinator must be HOST:PORT"),
    (["--coordinator", "h:70000", "--num-processes", "2", "--process-id", "0"], {}, "port in [1, 65535]"),
    (["--coordinator", "a b:1", "--num-processes", "2", "--process-id", "0"], {}, "--coordinator must be"),
    (["--coordinator", "h:1", "--num-processes", "0", "--process-id", "0"], {}, "--num-processes must be an integer >= 1"),
    (["--coordinator", "h:1", "--num-processes", "two", "--process-id", "0"], {}, "--num-processes must be"),
    (["--coordinator", "h:1", "--num-processes", "2", "--process-id", "2"], {}, "--process-id must be an integer in [0, 2)"),
    (["--coordinator", "h:1", "--num-processes", "2", "--process-id", "-1"], {}, "in [0, 2)"),
    (["--coordinator", "h:1"], {}, "--coordinator given without --num-processes and --process-id"),
    (["--num-processes", "2", "--process-id", "1"], {}, "given without --coordinator"),
    (["--process-id", "0"], {}, "given without"),
    (["--distributed", "yes"], {}, "--distributed must be 'auto'"),
    ([], {"DELTASORT_NUM_PROCESSES": "2"}, "$DELTASORT_NUM_PROCESSES given without"),
    ([], {"DELTASORT_COORDINATOR": "h:1", "DELTASORT_NUM_PROCESSES": "2", "DELTASORT_PROCESS_ID": "5"},
     "$DELTASORT_PROCESS_ID must be an integer in [0, 2)"),
    (["--coordinator", "h:1", "--num-processes", "2", "--process-id", "0"], {"DELTASORT_INIT_TIMEOUT_S": "0"},
     "$DELTASORT_INIT_TIMEOUT_S must be an integer in [1, 3600]"),
    ([], {"DELTASORT_DISTRIBUTED": "sometimes"}, "$DELTASORT_DISTRIBUTED must be 'auto'"),
])
def test_cli__bad_multiprocess_options_exit_2_before_jax_starts(argv, env, message, monkeypatch, capsys):
    for name in (distributed.ENV_COORDINATOR, distributed.ENV_NUM_PROCESSES, distributed.ENV_PROCESS_ID,
                 distributed.ENV_DISTRIBUTED, distributed.ENV_INIT_TIMEOUT, distributed.ENV_PEER_TIMEOUT):
        monkeypatch.delenv(name, raising=False)
    for name, value in env.items():
        monkeypatch.setenv(name, value)
    assert main([*argv, "scene"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("deltasort: error: ") and message in err, err
    assert not jax.distributed.is_initialized()


def test_cluster_spec__none_alone_and_the_values_when_all_three_are_given():
    assert distributed.cluster_spec(environ={}) is None
    spec = distributed.cluster_spec("node-1.cluster:12355", "4", 3, environ={"DELTASORT_PEER_TIMEOUT_S": "7"})
    assert spec == distributed.ClusterSpec("node-1.cluster:12355", 4, 3, False, distributed.INIT_TIMEOUT_S, 7)
    env = {"DELTASORT_COORDINATOR": "[::1]:9000", "DELTASORT_NUM_PROCESSES": "2", "DELTASORT_PROCESS_ID": "1"}
    assert distributed.cluster_spec(environ=env) == distributed.ClusterSpec("[::1]:9000", 2, 1)
    assert distributed.cluster_spec(distributed="auto", environ={}).auto
    assert distributed.cluster_spec(environ={"DELTASORT_DISTRIBUTED": "1"}).auto  # the older switch


def test_cli__a_coordinator_that_never_answers_is_a_clear_error_after_the_timeout():
    port = _free_port()
    t0 = time.monotonic()
    res = subprocess.run(_cli(*_cluster(port, 1), "scene"), capture_output=True, text=True,
                         env=_env(DELTASORT_INIT_TIMEOUT_S="2"), timeout=60)
    assert res.returncode == distributed.EXIT_LOST
    assert res.stderr.startswith("deltasort: error: could not start the multi-process run within 2 s"), res.stderr
    assert f"127.0.0.1:{port}" in res.stderr and res.stdout == ""
    assert time.monotonic() - t0 < 30
