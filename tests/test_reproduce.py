"""``reproduce`` end to end on the test profile's sizes (the GA included): the CSVs,
REPORT.md naming every number of the paper's Tables 2-4, and manifest.json."""

from __future__ import annotations

import json
import subprocess
import sys
import textwrap
from pathlib import Path

import pandas as pd
import pytest

from deltasort_jax.cli.main import build_parser
from deltasort_jax.planners.ga import GAConfig
from deltasort_jax.report.render import write_report
from deltasort_jax.runtime import sweeps
from deltasort_jax.studies import reproduce
from deltasort_jax.studies.context import Context
from deltasort_jax.studies.paper import PAPER_MATCHING_SPEED, paper_table
from deltasort_jax.studies.sizes import CHUNKS, GA

REPO = Path(__file__).resolve().parents[1]
FILES = ["table2_beats.csv", "table2_stats.csv", "table2_samples.csv", "table3.csv", "table3_trend.csv",
         "table4.csv", "table4_runs.csv", "matching_speed.csv", "matching_speed_summary.csv",
         "matching_speed_grid.csv", "REPORT.md", "manifest.json"]


COMMAND = "deltasort reproduce --seed 1 (test profile)"


def run_test_profile(out, steps):
    ctx = Context(out_dir=out, cache_dir=out / ".cache", progress=False, **CHUNKS["test"])
    manifest = reproduce.run(ctx, seed=1, profile="test", ga_config=GAConfig(**GA["test"]), steps=steps,
                             command=COMMAND)
    write_report(out)
    return 0 if manifest["ok"] else 1


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("reproduce")
    rc = run_test_profile(out, ["table2", "table3", "table4", "matching-speed"])
    return rc, out


def test_reproduce_tiny__writes_every_table_the_report_and_the_manifest(tiny_run):
    rc, out = tiny_run
    assert rc == 0
    for name in FILES:
        assert (out / name).exists(), name
    assert (out / ".cache" / ".gitignore").read_text() == "*\n"
    stats = pd.read_csv(out / "table2_stats.csv").set_index("strategy")
    # GES ran on the GA's planner (2 beats in the test profile)
    assert stats.loc["GES1", "n_beats"] == 2 and stats.loc["GES1", "mean_beat_time_s"] > 0


def test_reproduce_tiny__every_json_is_strict(tiny_run):
    """No NaN / Infinity in any JSON reproduce wrote (the cache's meta.json included)."""
    _, out = tiny_run

    def refuse(constant):
        raise ValueError(f"non-strict JSON constant {constant}")

    paths = sorted(out.rglob("*.json"))
    assert out / "manifest.json" in paths
    for path in paths:
        json.loads(path.read_text(), parse_constant=refuse)


def test_reproduce_tiny__report_names_every_paper_number(tiny_run):
    _, out = tiny_run
    text = (out / "REPORT.md").read_text()
    numbers = set()
    for n in (2, 3, 4):
        t = paper_table(n, as_str=True)
        for col in t.columns:
            if col in ("beat", "strategy"):
                continue
            numbers.update(v for v in t[col] if v not in ("", "mean", "sd"))
    numbers.update(f"{v:.2f}" for v in PAPER_MATCHING_SPEED.values())
    missing = sorted(v for v in numbers if v not in text)
    assert not missing, missing
    for phrase in ("What reproduced and what did not", "Table 2", "Table 3", "Table 4", "Matching speed",
                   "**Why.**"):
        assert phrase in text


def test_reproduce_tiny__manifest_records_configuration_versions_git_and_times(tiny_run):
    _, out = tiny_run
    m = json.loads((out / "manifest.json").read_text())
    assert m["command"] == COMMAND
    assert m["seed"] == 1 and m["quick"] is True
    assert m["sizes"]["table4"] == {"seeds": 4, "beats": 6}
    assert m["scene"]["a_max_mm_s2"] > 0 and "slots_mm" in m["scene"]
    for pkg in ("python", "jax", "jaxlib", "numpy", "optax", "pandas", "matplotlib", "scipy"):
        assert m["versions"][pkg], pkg
    assert set(m["git"]) >= {"commit", "dirty"}
    assert m["devices"] and m["platform"] == "cpu"
    assert [s["step"] for s in m["steps"]] == ["table2", "table3", "table4", "matching-speed"]
    assert all(s["status"] == "ok" and s["wall_s"] >= 0 for s in m["steps"])
    assert m["total_wall_s"] >= sum(s["wall_s"] for s in m["steps"])


def test_reproduce_tiny__rerun_reuses_every_finished_chunk(tiny_run, monkeypatch):
    _, out = tiny_run
    def no_compute(*a, **k):
        raise AssertionError("a finished chunk was recomputed")

    before = pd.read_csv(out / "table4_runs.csv")
    monkeypatch.setattr(sweeps, "batch_apply", no_compute)  # every sweep chunk is computed through it
    assert run_test_profile(out, ["table4", "matching-speed"]) == 0
    pd.testing.assert_frame_equal(pd.read_csv(out / "table4_runs.csv"), before)


def test_every_experiment_command__has_help_with_the_common_options():
    parser = build_parser()
    sub = next(a for a in parser._actions if a.__class__.__name__ == "_SubParsersAction")
    for name in ("table2", "table3", "table4", "matching-speed", "reproduce"):
        text = sub.choices[name].format_help()
        for opt in ("--seed", "--out", "--scene", "--no-progress"):
            assert opt in text, (name, opt)
    assert "--quick" in sub.choices["reproduce"].format_help()
    assert "--tiny" not in sub.choices["reproduce"].format_help()


# runs each script as ``python SCRIPT --help`` would (as __main__, its folder first on
# sys.path), all in one fresh interpreter: the package is imported once, not five times
_SCRIPTS_CHILD = textwrap.dedent("""
    import contextlib, io, json, os, runpy, sys

    results = {}
    for path in sys.argv[1:]:
        sys.argv, sys.path[0] = [path, "--help"], os.path.dirname(path)
        out, err, code = io.StringIO(), io.StringIO(), 0
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
            try:
                runpy.run_path(path, run_name="__main__")
            except SystemExit as exc:
                code = exc.code if isinstance(exc.code, int) else int(exc.code is not None)
        results[os.path.basename(path)] = [code, out.getvalue(), err.getvalue()]
    print(json.dumps(results))
""")


def test_experiment_scripts__are_thin_wrappers_of_the_cli():
    scripts = ("table2", "table3", "table4", "matching_speed", "reproduce")
    child = [sys.executable, "-c", _SCRIPTS_CHILD, *(str(REPO / "experiments" / f"{s}.py") for s in scripts)]
    done = subprocess.run(child, capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    results = json.loads(done.stdout)
    for script in scripts:
        returncode, stdout, stderr = results[f"{script}.py"]
        assert returncode == 0, stderr
        assert "--out" in stdout
