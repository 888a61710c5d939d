"""Output paths, strict JSON, atomic files and Ctrl-C (issue 10, cases 9, 16-21, 24-26).

Every bad output path is refused before any work: exit 2, one ``deltasort: error:``
line naming the option and the path, no traceback, nothing written or changed.
"""

from __future__ import annotations

import glob
import json
import math
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from matplotlib.figure import Figure

from deltasort_jax import files
from deltasort_jax.cli.main import INTERRUPTED, main
from deltasort_jax.studies import bounds

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture
def tree(tmp_path, monkeypatch):
    """A folder with a file ``afile``, a folder ``d`` and a (dummy) event log ``ev.csv``."""
    monkeypatch.chdir(tmp_path)
    (tmp_path / "afile").write_text("x\n")
    (tmp_path / "d").mkdir()
    (tmp_path / "ev.csv").write_text("beat,slot\n")
    return tmp_path


def _listing(root: Path) -> dict[str, bytes]:
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


TRAJ = ["trajectory", "--events", "ev.csv"]
CASES = [
    # 9: simulate --events under a file, to a folder, to a missing folder
    (["simulate", "--events", "afile/ev.csv"], "--events afile/ev.csv is under the file afile"),
    (["simulate", "--events", "d"], "--events must be a file, got the folder d"),
    (["simulate", "--events", "nod/ev.csv"], "--events nod/ev.csv: the folder nod does not exist"),
    (["simulate", "--events", ""], "--events must be a file path, got an empty string"),
    (["simulate", "--policy", "order", "--plan", "ev.csv", "--events", "ev.csv"], "--events ev.csv is the input --plan"),
    (["simulate", "--layout", "ev.csv", "--events", "ev.csv"], "--events ev.csv is the input --layout"),
    # 16: trajectory --out a folder or under a file; --flagged and workspace --figure under a file
    ([*TRAJ, "--out", "d"], "--out must be a file, got the folder d"),
    ([*TRAJ, "--out", "afile/t.csv"], "--out afile/t.csv is under the file afile"),
    (["joint-report", "--flagged", "afile/f.csv"], "--flagged afile/f.csv is under the file afile"),
    (["joint-report", "--events", "ev.csv", "--flagged", "ev.csv"], "--flagged ev.csv is the input --events"),
    (["workspace", "--figure", "afile/w.png"], "--figure afile/w.png is under the file afile"),
    (["workspace", "--figure", "w.gif"], "--figure w.gif: the suffix must be one of .png, .pdf, .svg"),
    # 17: trajectory --figure to a bad path (and no CSV left behind)
    ([*TRAJ, "--out", "t.csv", "--figure", "afile/x.png", "--beat", "0", "--slot", "0"],
     "--figure afile/x.png is under the file afile"),
    ([*TRAJ, "--out", "t.csv", "--figure", "t.txt", "--beat", "0", "--slot", "0"], "--figure t.txt: the suffix"),
    ([*TRAJ, "--out", "t.png", "--figure", "t.png", "--beat", "0", "--slot", "0"], "--figure t.png is the input --out"),
    # 18: the input event log is never overwritten
    ([*TRAJ, "--out", "ev.csv"], "--out ev.csv is the input --events"),
    ([*TRAJ, "--out", "./d/../ev.csv"], "is the input --events"),
    # 20: folders under a file; a file as a folder (the existing table2/3/4 message)
    (["table2", "--out", "afile/r"], "out afile/r is under the file afile"),
    (["matching-speed", "--out", "afile/r"], "out afile/r is under the file afile"),
    (["bound", "--out", "afile/r"], "out afile/r is under the file afile"),
    (["tune-lambda", "--out", "afile"], "out must be a folder, got the file afile"),
    (["calibrate", "--out", "afile"], "out must be a folder, got the file afile"),
    (["figures", "--out", "afile"], "out must be a folder, got the file afile"),
    (["table3", "--out", "afile"], "out must be a folder, got the file afile"),
    (["reproduce", "--quick", "--out", "afile/r"], "out afile/r is under the file afile"),
    (["report", "--out", "afile"], "out must be a results folder, got afile (a file)"),
]


@pytest.mark.parametrize("argv, message", CASES, ids=[" ".join(c[0]) for c in CASES])
def test_bad_output_path__exit_2_before_any_work(tree, capsys, argv, message):
    before = _listing(tree)
    assert main(argv) == 2
    err = capsys.readouterr().err
    lines = [line for line in err.splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].startswith("deltasort: error: "), err
    assert message in lines[0], err
    assert "Traceback" not in err
    assert _listing(tree) == before  # nothing written, nothing changed


def test_unwritable_folder__is_refused(tree, capsys):
    if os.geteuid() == 0:
        pytest.skip("root writes everywhere")
    ro = tree / "ro"
    ro.mkdir()
    ro.chmod(0o555)
    try:
        assert main(["simulate", "--events", "ro/ev.csv"]) == 2
        assert "--events ro/ev.csv: the folder ro is not writable" in capsys.readouterr().err
    finally:
        ro.chmod(0o755)


# 21: a corrupted table3.csv in a results folder
@pytest.mark.parametrize("content", [b"garbage,x\n1,2\n", b"\x00\xff\xfe\n"], ids=["no columns", "binary"])
@pytest.mark.parametrize("command", [["figures", "--quick", "--no-progress"], ["report"]], ids=["figures", "report"])
def test_corrupted_table3__error_names_the_file(tmp_path, capsys, command, content):
    (tmp_path / "table3.csv").write_bytes(content)
    before = _listing(tmp_path)
    assert main([*command, "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("deltasort: error: ") and err.count("\n") == 1, err
    assert f"{tmp_path / 'table3.csv'}:" in err and "rerun the study" in err
    assert _listing(tmp_path) == before


# strict JSON (24, 25 and every JSON the tool writes or prints)
def _refuse(constant):
    raise ValueError(f"non-strict JSON constant {constant}")


def test_json_text__no_nan_or_infinity_and_read_json_gives_the_numbers_back(tmp_path):
    obj = {"a": math.nan, "b": [1.0, -math.inf], "c": {"d": np.float32("inf"), "e": 2}, "ok": None}
    text = files.json_text(obj)
    parsed = json.loads(text, parse_constant=_refuse)
    assert parsed == {"a": None, "a_reason": "not finite (nan)", "b": [1.0, None],
                      "c": {"d": None, "d_reason": "not finite (inf)", "e": 2}, "ok": None}
    path = tmp_path / "s.json"
    files.atomic_write_text(path, text)
    back = files.read_json(path)
    assert math.isnan(back["a"]) and back["b"][0] == 1.0 and math.isnan(back["b"][1])
    assert back["c"]["d"] == math.inf and back["ok"] is None
    # finite values are written exactly as json.dumps writes them
    finite = {"x": 0.1 + 0.2, "y": [1, 2.5], "z": "s"}
    assert files.json_text(finite) == json.dumps(finite, indent=2)


def test_bound_summary_of_one_beat__strict_json_with_a_reason():
    """Case 24 (``bound --beats 1 --ga-beats 0 --json``): one beat has no interval."""
    cols = ["bt_fs_s", "bt_greedy_nc_s", "bt_greedy_s", "bt_assignment_s", "bt_best_known_s", "bt_lower_bound_s",
            "bt_opt_exact_s"]
    df = pd.DataFrame({"order": ["bottom_to_top"], "belt_speed_mm_s": [0.0], **{c: [29.0 - 0.1 * i]
                       for i, c in enumerate(cols)}, "bt_ga_s": [math.nan]})
    res = json.loads(files.json_text(bounds.summarize(df)), parse_constant=_refuse)["1@0"]
    assert res["gain_greedy_pct"][1:] == [None, None] and "one beat" in res["gain_ci95_reason"]
    assert "gain_ga_pct" not in res  # the GA did not run: no entry, no NaN


def test_read_json__a_corrupted_file_names_it(tmp_path):
    path = tmp_path / "bounds_summary.json"
    path.write_text("{not json")
    with pytest.raises(ValueError, match="bounds_summary.json: not a readable JSON file"):
        files.read_json(path)


# atomic files (19): a failed write leaves the previous file and no temporary
def test_atomic_writers__a_failure_leaves_the_previous_file(tmp_path):
    csv = tmp_path / "t.csv"
    files.atomic_write_csv(csv, pd.DataFrame({"a": [1.5, 2.0]}))
    old = csv.read_bytes()
    assert old == b"a\n1.5\n2\n"

    class Boom:
        def to_csv(self, **kwargs):
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        files.atomic_write_csv(csv, Boom())
    fig = Figure(figsize=(1, 1))
    png = tmp_path / "f.png"
    files.atomic_savefig(fig, png, dpi=20)
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert csv.read_bytes() == old
    assert sorted(p.name for p in tmp_path.iterdir()) == ["f.png", "t.csv"]


def test_no_plain_writes_in_the_package():
    """Every file the tool writes goes through deltasort_jax.files (atomic)."""
    plain = re.compile(r"\.to_csv\(|\.write_text\(|\.write_bytes\(|\.savefig\(|\bjson\.dump\(|\bnp\.save"
                       r"|open\([^)]*[\"'][wa]")
    offenders = [f"{path.relative_to(REPO)}: {m.group(0)}" for path in (REPO / "deltasort_jax").rglob("*.py")
                 if path.name != "files.py" for m in plain.finditer(path.read_text())]
    assert not offenders, offenders


# Ctrl-C (19, 26): a real SIGINT to a small sweep
def test_sigint_during_a_sweep__one_line_exit_130_and_the_chunks_are_kept(tmp_path):
    out = tmp_path / "r"
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    proc = subprocess.Popen(
        [sys.executable, "-m", "deltasort_jax", "--devices", "1", "table3", "--out", str(out), "--beats",
         "100000", "--speeds", "7", "--strategies", "FS1", "--chunk-size", "64", "--no-progress",
         "--no-jax-cache"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env, cwd=tmp_path)
    deadline = time.monotonic() + 120
    while not glob.glob(str(out / ".cache" / "*" / "chunk_00000.npz")):
        assert proc.poll() is None and time.monotonic() < deadline, proc.communicate()
        time.sleep(0.05)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err
    assert err.strip().splitlines() == [INTERRUPTED]
    chunks = sorted(glob.glob(str(out / ".cache" / "*" / "chunk_*.npz")))
    assert chunks
    for chunk in chunks:  # every chunk written is complete
        with np.load(chunk) as z:
            assert "beat_time_s" in z.files or len(z.files) > 2
    assert not glob.glob(str(out / "**" / "*.tmp"), recursive=True)
    assert not (out / "table3.csv").exists()
