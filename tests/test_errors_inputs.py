"""Bad inputs are refused before any work (issue 10, inputs): exit 2, one
``deltasort: error:`` line naming the parameter, file, row or key, no traceback.

Every case is refused before anything is compiled, so the whole file runs in-process
in a few seconds. A case is ``(id, argv, expected text of the error line, files)``:
``files`` maps a name to the text (str) or bytes written under ``tmp_path`` first;
``{tmp}`` in ``argv`` and in a text is replaced by ``tmp_path``. Case numbers are those
of the issue's table.
"""

from __future__ import annotations

import jax
import numpy as np
import pytest

from deltasort_jax.cli.main import main
from deltasort_jax.model.layouts import random_beats
from deltasort_jax.model.scene import Scene
from deltasort_jax.runtime.sweeps import beats_for_seeds

EVENT_HEADER = ("beat,slot,item,status,t_start_s,t_pick_s,pick_x_mm,pick_y_mm,t_place_s,place_x_mm,"
                "place_y_mm,pick_path_mm,place_path_mm,policy,order\n")


def _event_row(beat="0", slot="3", status="picked") -> str:
    return f"{beat},{slot},7,{status},0.0,0.2,100.0,-200.0,0.5,0.0,200.0,300.0,400.0,greedy,bottom_to_top\n"


def _layout(x_of_item0: float) -> str:
    rows = [f"{j},{399.0 - 3 * j if j else x_of_item0},-200.0" for j in range(60)]
    return "item,x_mm,y_mm\n" + "\n".join(rows) + "\n"


TRAJECTORY = ["trajectory", "--events", "{tmp}/ev.csv", "--out", "{tmp}/traj.csv"]


BIG_SEED = "99999999999999999999"
CASES = [
    # 1: a folder or an empty name as --scene
    ("scene-folder", ["scene", "--scene", "{tmp}"], "is a folder", {}),
    ("scene-empty-name", ["scene", "--scene", ""], "scene must be a TOML file or one of the presets", {}),
    ("preset-cycle", ["scene", "--scene", "{tmp}/s.toml"], "leads back to", {"s.toml": 'preset = "{tmp}/s.toml"\n'}),
    ("preset-number", ["scene", "--scene", "{tmp}/s.toml"], "preset must be a preset name or a TOML file, got 5",
     {"s.toml": "preset = 5\n"}),
    # 2: a slot of strings, a binary TOML, an empty layout CSV
    ("slot-strings", ["scene", "--scene", "{tmp}/s.toml"], "slots_mm['bottom_to_top'] must be a list",
     {"s.toml": 'slots_mm = { bottom_to_top = [["a", "b"]] }\n'}),
    ("binary-toml", ["scene", "--scene", "{tmp}/s.toml"], "s.toml: invalid TOML: not UTF-8",
     {"s.toml": b"\xff\xfe\x00\x81binary"}),
    ("empty-layout", ["simulate", "--layout", "{tmp}/l.csv"], "l.csv: empty file", {"l.csv": ""}),
    ("binary-layout", ["simulate", "--layout", "{tmp}/l.csv"], "l.csv: not a CSV file",
     {"l.csv": b"\xff\xfe\x00\x81\n\x00\xff"}),
    ("layout-folder", ["simulate", "--layout", "{tmp}"], "cannot be read", {}),
    # 3: a duplicated slot, zero box pitch
    ("duplicated-slot", ["scene", "--scene", "{tmp}/s.toml"], "slots_mm['bottom_to_top'][0] and [1] are the same",
     {"s.toml": "items_per_beat = 2\nbox_rows = 1\nbox_cols = 2\nitem_density_per_m = 10\n"
                "slots_mm = { bottom_to_top = [[0, 200], [0, 200]], top_to_bottom = [[0, 200], [10, 200]] }\n"}),
    ("zero-pitch", ["scene", "--scene", "{tmp}/s.toml"], "box_pitch_x_mm must be in (0, 100000]",
     {"s.toml": "box_pitch_x_mm = 0\n"}),
    # 4: values that overflow float32, and other finite ranges
    ("v-max-1e300", ["scene", "--scene", "{tmp}/s.toml"], "v_max_mm_s must be in (0, 100000]",
     {"s.toml": "v_max_mm_s = 1e300\n"}),
    ("a-max-1e300", ["simulate", "--scene", "{tmp}/s.toml"], "a_max_mm_s2 must be in (0, 1e+08]",
     {"s.toml": "a_max_mm_s2 = 1e300\n"}),
    ("lambda-1e300", ["scene", "--scene", "{tmp}/s.toml"], "lambda must be in [0, 1e+09]",
     {"s.toml": "lambda = 1e300\n"}),
    ("coordinate-1e300", ["scene", "--scene", "{tmp}/s.toml"], "x_max_mm must lie in [-100000, 100000] mm",
     {"s.toml": "x_max_mm = 1e300\n"}),
    ("arm-zero", ["scene", "--scene", "{tmp}/s.toml"], "active_arm_mm must be in (0, 100000]",
     {"s.toml": "active_arm_mm = 0\n"}),
    ("work-z-above-base", ["scene", "--scene", "{tmp}/s.toml"], "work_z_mm must be < 0",
     {"s.toml": "work_z_mm = 10\n"}),
    ("pair-of-strings", ["scene", "--scene", "{tmp}/s.toml"], "start_xy_mm must be a list of 2 numbers",
     {"s.toml": 'start_xy_mm = ["a", 0]\n'}),
    # 5: a robot that cannot reach the band its bows sweep
    ("unreachable-band", ["simulate", "--scene", "{tmp}/s.toml"], "reaches only 0.0 % of the band its bows sweep",
     {"s.toml": "active_arm_mm = 50\nslave_arm_mm = 60\n"}),
    ("joint-report-unreachable", ["joint-report", "--scene", "{tmp}/s.toml"], "reaches only 93.8 % of the band",
     {"s.toml": "work_z_mm = -1000\n"}),
    ("slave-arm-short", ["scene", "--scene", "{tmp}/s.toml"], "slave_arm_mm must be > active_arm_mm",
     {"s.toml": "slave_arm_mm = 300\n"}),
    # 6: a run too large to hold
    ("beats-1e8", ["simulate", "--beats", "100000000"], "beats must be <=", {}),
    # 7: seeds out of [0, 2^32 - 2^24) in every command
    ("simulate-seed", ["simulate", "--seed", BIG_SEED], "seed must be an integer in [0, 4278190080)", {}),
    ("bench-seed", ["bench", "--seed", BIG_SEED], "seed must be an integer in [0, 4278190080)", {}),
    ("joint-report-seed", ["joint-report", "--seed", "-1"], "seed must be an integer in", {}),
    ("tune-lambda-seed", ["tune-lambda", "--seed", BIG_SEED, "--out", "{tmp}/o"], "seed must be an integer in", {}),
    ("bound-seed", ["bound", "--seed", BIG_SEED, "--out", "{tmp}/o"], "seed must be an integer in", {}),
    ("calibrate-seed", ["calibrate", "--seed", BIG_SEED, "--out", "{tmp}/o"], "seed must be an integer in", {}),
    ("figures-seed", ["figures", "--seed", BIG_SEED, "--out", "{tmp}/o"], "seed must be an integer in", {}),
    ("table3-seed", ["table3", "--seed", BIG_SEED, "--out", "{tmp}/o"], "seed must be an integer in", {}),
    # 8: an item far upstream of a continuous stream
    ("item-at-1e9", ["simulate", "--mode", "continuous", "--layout", "{tmp}/l.csv"],
     "every item must lie within the stream's extent", {"l.csv": _layout(1e9)}),
    # 10, 11, 12: bench's counts; bench has no --lambda
    ("bench-repeats-0", ["bench", "--repeats", "0"], "repeats must be an integer in [1, 1000]", {}),
    ("bench-numpy-batch-0", ["bench", "--numpy-batch", "0"], "numpy-batch must be an integer in [1,", {}),
    ("bench-lambda", ["bench", "--lambda", "5"], "unrecognized arguments: --lambda 5", {}),
    # 13, 14, 15: event logs checked row by row, and --top
    ("events-slot-999", TRAJECTORY, "events row 0, column slot: must be an integer in [0, 60)",
     {"ev.csv": EVENT_HEADER + _event_row(slot="999")}),
    ("events-unknown-status", TRAJECTORY, "events row 1, column status: must be one of ('picked', 'missed')",
     {"ev.csv": EVENT_HEADER + _event_row() + _event_row(status="dropped")}),
    ("events-beat-minus-1", TRAJECTORY, "events row 0, column beat: must be an integer >= 0",
     {"ev.csv": EVENT_HEADER + _event_row(beat="-1")}),
    ("events-slot-fraction", TRAJECTORY, "events row 0, column slot: must be an integer",
     {"ev.csv": EVENT_HEADER + _event_row(slot="2.5")}),
    ("events-binary", TRAJECTORY, "ev.csv: not a CSV file", {"ev.csv": b"\xff\xfe\x00\x81\n\x00\xff"}),
    ("events-folder", ["trajectory", "--events", "{tmp}", "--out", "{tmp}/traj.csv"], "cannot be read", {}),
    ("plan-not-integer", ["simulate", "--policy", "order", "--beats", "1", "--plan", "{tmp}/p.csv"],
     "p.csv: row 1, column item: must be an integer, got 'x'", {"p.csv": "beat,item\n0,3\n0,x\n"}),
    ("table4-chunk-too-large", ["table4", "--beats", "100000", "--out", "{tmp}/o"],
     "chunk-size x beats = 200 x 100000 must be <=", {}),
    ("table3-chunk-too-large", ["table3", "--chunk-size", "1000000", "--out", "{tmp}/o"],
     "chunk-size must be <=", {}),
    ("joint-report-beats-1e8", ["joint-report", "--beats", "100000000"], "beats must be <=", {}),
    ("joint-report-chunk-0", ["joint-report", "--chunk", "0"], "chunk must be >= 1", {}),
    ("trajectory-top-minus-1", TRAJECTORY + ["--top", "-1"], "top must be >= 0",
     {"ev.csv": EVENT_HEADER + _event_row()}),
    # 22: device counts
    ("devices-1000", ["--devices", "1000", "scene"], "devices must be an integer in [1, 256]", {}),
    # 23: one speed cannot place a matching speed
    ("tune-lambda-one-speed", ["tune-lambda", "--quick", "--speeds", "7", "--out", "{tmp}/o"],
     "speeds must list at least 2 distinct belt speeds", {}),
]


def _error_line(capsys) -> str:
    err = capsys.readouterr().err
    assert "Traceback" not in err
    lines = [line for line in err.splitlines() if line.startswith("deltasort")]
    assert len(lines) == 1 and lines[0].startswith("deltasort: error: "), err
    return lines[0]


@pytest.mark.parametrize("argv, expected, files", [c[1:] for c in CASES], ids=[c[0] for c in CASES])
def test_bad_input__is_one_error_line_and_exit_2(argv, expected, files, tmp_path, capsys):
    for name, content in files.items():
        path = tmp_path / name
        if isinstance(content, bytes):
            path.write_bytes(content)
        else:
            path.write_text(content.replace("{tmp}", str(tmp_path)))
    argv = [a.replace("{tmp}", str(tmp_path)) for a in argv]
    assert _exit_code(argv) == 2
    assert expected in _error_line(capsys)
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(files)  # nothing written


def _exit_code(argv: list[str]) -> int:
    """``main``'s return value, or the code of argparse's ``SystemExit`` (unknown options)."""
    try:
        return main(argv)
    except SystemExit as exc:
        return int(exc.code)


def test_bad_devices_variable__names_it(monkeypatch, capsys):
    monkeypatch.setenv("DELTASORT_DEVICES", "abc")
    assert main(["scene"]) == 2
    assert "DELTASORT_DEVICES must be an integer in [1, 256], got 'abc'" in _error_line(capsys)


def test_a_seed_above_2_31__draws_the_layout_simulate_draws():
    """Seeds run up to 2^32 - 2^24: a sweep's layout of seed s is simulate's layout of s."""
    seed = 3_000_000_000
    scene = Scene()
    sweep = beats_for_seeds(np.array([seed]), scene, 1, False, np.float32)[0]
    simulate = np.asarray(random_beats(jax.random.PRNGKey(seed), scene, 1, dtype=np.float32))
    assert np.array_equal(sweep, simulate)
    assert not np.array_equal(sweep, beats_for_seeds(np.array([seed - 2**31]), scene, 1, False, np.float32)[0])
