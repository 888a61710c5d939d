"""Joint-space trajectories of event logs and the joint-limit reports
(deltasort_jax/robot/trajectory.py, deltasort_jax/cli/kinematics.py)."""

from __future__ import annotations

import functools
import json

import jax
import jax.numpy as jnp
import numpy as np
import pandas as pd
import pytest

from deltasort_jax.engine.events import events_frame
from deltasort_jax.engine.simulate import simulate_run_jit
from deltasort_jax.model.layouts import random_beats
from deltasort_jax.model.motion import bow_path_length, modified_trapezoid_duration
from deltasort_jax.model.scene import Scene, make_params
from deltasort_jax.robot import trajectory as tr
from deltasort_jax.robot.kinematics import ik, make_kin
from deltasort_jax.runtime.parallel import programs_compiled

SCENE = Scene()
PARAMS = make_params(SCENE, dtype=np.float64)
KIN = make_kin(SCENE, np.float64)
Z0 = SCENE.work_z_mm

_segment_times = jax.jit(tr.segment_times)


def _samples(t, a, b):
    """JointSample at times t (M,) of the move a -> b, through the package's own
    fixed-size batched sampler (one compile shared by every test)."""
    t = np.asarray(t, np.float64)
    ab = lambda v: np.broadcast_to(np.asarray(v, np.float64), (len(t), 2))
    return tr.joint_samples(t, ab(a), ab(b), PARAMS, np.float64(Z0), KIN)


def _one_move(a, b):
    """Moves holding the single move a -> b (for events_peaks)."""
    one = lambda *v: np.asarray([v], np.float64)
    return tr.Moves(beat=np.array([0]), slot=np.array([0]), item=np.array([0]), kind=np.array([0]),
                    t0_s=np.array([0.0]), start_xy=one(*a), end_xy=one(*b),
                    duration_s=np.array([_duration(a, b)]))


@functools.cache
def _run(mode: str, beats: int = 2, order: str = "top_to_bottom", seed: int = 0):
    """(layout, BeatResult as numpy, events DataFrame) of a float64 simulation."""
    lay = np.asarray(random_beats(jax.random.PRNGKey(seed), SCENE, beats, stream=mode == "continuous",
                                  dtype=np.float64))
    params = make_params(SCENE, order, 7.0, dtype=np.float64)
    res = jax.tree_util.tree_map(np.asarray, simulate_run_jit(lay, params, policy="greedy", mode=mode))
    return lay, res, events_frame(res, "greedy", order)


def _duration(a, b):
    d = float(np.hypot(*(np.asarray(b) - np.asarray(a))))
    return float(modified_trapezoid_duration(bow_path_length(d, SCENE.h_mm, SCENE.corner_radius_mm),
                                             SCENE.v_max_mm_s, SCENE.a_max_mm_s2))


def test_joint_speeds_and_accelerations__match_finite_differences_of_dense_angles():
    a, b = (-250.0, -300.0), (120.0, 260.0)
    duration = _duration(a, b)
    h = 1e-6
    t = np.linspace(2e-3, duration - 2e-3, 400)
    js = _samples(np.concatenate([t, t + h, t - h]), a, b)
    th_0, th_p, th_m = np.split(js.theta, 3)
    fd_omega = (th_p - th_m) / (2 * h)
    fd_alpha = (th_p - 2 * th_0 + th_m) / h**2
    omega, alpha = js.omega[:400], js.alpha[:400]
    np.testing.assert_allclose(omega, fd_omega, atol=1e-5 * np.abs(omega).max())
    # the acceleration jumps where a corner arc begins or ends: skip those samples
    tb = np.asarray(_segment_times(jnp.asarray(a), jnp.asarray(b), PARAMS)[0])
    away = np.min(np.abs(t[:, None] - tb[None, :]), axis=1) > 10 * h
    assert away.sum() > 380
    np.testing.assert_allclose(alpha[away], fd_alpha[away], atol=2e-3 * np.abs(alpha).max())
    assert np.abs(omega).max() > 5.0 and np.abs(alpha).max() > 500.0  # a real move


def test_trajectory__move_ends_equal_the_event_log_points():
    _, _, ev = _run("single")
    moves = tr.moves_from_events(ev, SCENE, "single")
    df = tr.sample_moves(moves, SCENE, dt_s=0.002)
    picked = ev[ev.status == "picked"].sort_values(["beat", "t_start_s"]).reset_index(drop=True)
    keys = ["beat", "slot", "move"]
    first = df.groupby(keys, sort=False).head(1).set_index(keys)
    last = df.groupby(keys, sort=False).tail(1).set_index(keys)
    idx = lambda kind: pd.MultiIndex.from_arrays([picked.beat, picked.slot, [kind] * len(picked)])
    fp, lp, fq, lq = first.loc[idx("pick")], last.loc[idx("pick")], first.loc[idx("place")], last.loc[idx("place")]
    xyz = lambda f: f[["x_mm", "y_mm", "z_mm"]].to_numpy()
    pick = np.c_[picked.pick_x_mm, picked.pick_y_mm, np.full(len(picked), Z0)]
    place = np.c_[picked.place_x_mm, picked.place_y_mm, np.full(len(picked), Z0)]
    # a pick starts at the previous place point of its beat, or at the start point
    prev = np.roll(place, 1, axis=0)
    new_beat = np.r_[True, picked.beat.to_numpy()[1:] != picked.beat.to_numpy()[:-1]]
    prev[new_beat, :2] = SCENE.start_xy_mm
    np.testing.assert_allclose(xyz(fp), prev, atol=1e-9)
    np.testing.assert_allclose(xyz(lp), pick, atol=1e-6)
    np.testing.assert_allclose(xyz(fq), pick, atol=1e-9)
    np.testing.assert_allclose(xyz(lq), place, atol=1e-6)
    np.testing.assert_allclose(fp.t_s, picked.t_start_s, atol=1e-9)
    np.testing.assert_allclose(lp.t_s, picked.t_pick_s, atol=1e-6)
    np.testing.assert_allclose(fq.t_s, picked.t_pick_s + SCENE.pick_dwell_s, atol=1e-9)
    np.testing.assert_allclose(lq.t_s, picked.t_place_s, atol=1e-6)
    # the angles are the IK of the point, and the robot is at rest at both ends
    th, ok = jax.jit(jax.vmap(ik, in_axes=(0, None)))(jnp.asarray(place), KIN)
    assert bool(ok.all())
    np.testing.assert_allclose(lq[["theta1_rad", "theta2_rad", "theta3_rad"]].to_numpy(), np.asarray(th),
                               atol=1e-9)
    for f in (fp, lp, fq, lq):
        assert np.abs(f[["omega1_rad_s", "omega2_rad_s", "omega3_rad_s"]].to_numpy()).max() < 1e-6
    # the samples of a move are dt apart, and its last one is the end point
    t = df[(df.beat == 0) & (df.slot == 0) & (df.move == "pick")]["t_s"].to_numpy()
    assert np.allclose(np.diff(t)[:-1], 0.002) and 0 < np.diff(t)[-1] <= 0.002 + 1e-12


def test_trajectory_csv__has_the_interface_columns_and_no_nan(tmp_path):
    _, _, ev = _run("single", beats=1)
    df = tr.sample_moves(tr.moves_from_events(ev, SCENE), SCENE, dt_s=0.005)
    path = tmp_path / "traj.csv"
    tr.write_trajectory_csv(path, df)
    back = pd.read_csv(path)
    need = ["beat", "slot", "move", "t_s", "x_mm", "y_mm", "z_mm", "theta1_rad", "theta2_rad", "theta3_rad",
            "omega1_rad_s", "omega2_rad_s", "omega3_rad_s", "alpha1_rad_s2", "alpha2_rad_s2", "alpha3_rad_s2"]
    assert set(need) <= set(back.columns)
    assert list(back.columns) == list(tr.TRAJECTORY_COLUMNS)
    assert set(back["move"]) == {"pick", "place"}
    assert not back.isna().any().any()
    assert (back["z_mm"] < 0).all()
    assert back["z_mm"].max() == pytest.approx(Z0 + SCENE.h_mm, abs=1e-6)
    assert np.all(np.diff(back["t_s"].to_numpy()) >= 0)  # one robot, time order


def test_continuous_log__starts_each_beat_where_the_last_ended_and_rejects_the_wrong_mode(tmp_path):
    _, res, ev = _run("continuous")
    moves = tr.moves_from_events(ev, SCENE, "continuous")
    first_of_beat1 = np.flatnonzero((moves.beat == 1) & (moves.kind == 0))[0]
    np.testing.assert_allclose(moves.start_xy[first_of_beat1], res.robot_xy[0], atol=1e-9)
    with pytest.raises(ValueError, match=r"beat 1, slot 0\): the pick move lasts .* --mode"):
        tr.moves_from_events(ev, SCENE, "single")
    with pytest.raises(ValueError, match="--scene"):
        tr.moves_from_events(ev, SCENE.replace(a_max_mm_s2=2 * SCENE.a_max_mm_s2), "continuous")
    path = tmp_path / "bad.csv"
    ev.drop(columns=["t_pick_s"]).to_csv(path, index=False)
    with pytest.raises(ValueError, match="missing columns"):
        tr.read_events_csv(path)


def test_sample_moves__an_unreachable_point_raises_naming_the_move(tmp_path):
    # a hand-written log: one pick at the workspace corner; at z = -1000 mm the
    # corners are out of reach
    scene = SCENE.replace(work_z_mm=-1000.0)
    pick, place = (380.0, -370.0), (0.0, 200.0)
    t_pick = _duration(scene.start_xy_mm, pick)
    t_place = t_pick + scene.pick_dwell_s + _duration(pick, place)
    row = dict(beat=0, slot=0, item=5, status="picked", t_start_s=0.0, t_pick_s=t_pick,
               pick_x_mm=pick[0], pick_y_mm=pick[1], t_place_s=t_place, place_x_mm=place[0],
               place_y_mm=place[1], pick_path_mm=0.0, place_path_mm=0.0, policy="greedy", order="x")
    missed = dict(row, item=6, status="missed", slot=None, t_start_s=None, pick_x_mm=None)
    path = tmp_path / "ev.csv"
    pd.DataFrame([row, missed]).to_csv(path, index=False)
    moves = tr.moves_from_events(tr.read_events_csv(path), scene)
    assert len(moves.kind) == 2  # the missed row is skipped
    with pytest.raises(ValueError, match="beat 0, slot 0, pick move: the point .* outside"):
        tr.sample_moves(moves, scene, 0.002)
    df = tr.sample_moves(moves, SCENE, 0.002)  # reachable at the default height
    assert not df.isna().any().any()


def test_move_peaks__catch_the_short_corner_arcs_of_a_short_move():
    a, b = (0.0, 0.0), (6.0, 3.0)  # R_eff = d / 2 = 3.35 mm
    pk = tr.events_peaks(_one_move(a, b), SCENE, 64)
    dense = _samples(np.linspace(0.0, float(pk.duration_s[0]), 3 * tr.SAMPLE_CHUNK), a, b)
    np.testing.assert_allclose(pk.speed[0], np.abs(dense.omega).max(axis=0), rtol=5e-3)
    np.testing.assert_allclose(pk.accel[0], np.abs(dense.alpha).max(axis=0), rtol=0.03)
    uniform = _samples(np.linspace(0.0, float(pk.duration_s[0]), 64), a, b)
    assert np.abs(uniform.alpha).max() < 0.8 * pk.accel[0].max()  # uniform underestimates
    sharp = tr.events_peaks(_one_move(a, b), SCENE.replace(corner_radius_mm=0.0), 64)
    assert np.all(np.isinf(sharp.accel))  # a sharp corner: unbounded acceleration


def test_joint_report__flags_a_move_when_the_limits_drop_below_its_peak():
    _, _, ev = _run("single", beats=1)
    moves = tr.moves_from_events(ev, SCENE)
    peaks = tr.events_peaks(moves, SCENE, 64)
    valid = np.ones(len(moves.kind), bool)
    vmax, amax = peaks.speed.max(axis=1), peaks.accel.max(axis=1)
    j = int(np.argmax(vmax))
    loose = SCENE.replace(max_joint_speed_rad_s=1e6, max_joint_accel_rad_s2=1e9)
    rep, flagged = tr.limit_report(peaks, valid, moves.beat, moves.slot, moves.kind, loose)
    assert rep["moves_flagged"] == 0 and flagged.empty
    # just below move j's peak speed: j and the moves at least as fast are flagged
    tight = loose.replace(max_joint_speed_rad_s=float(vmax[j]) - 1e-6)
    rep, flagged = tr.limit_report(peaks, valid, moves.beat, moves.slot, moves.kind, tight)
    assert rep["moves_over_speed_limit"] == 1 == len(flagged)
    row = flagged.iloc[0]
    assert (row.beat, row.slot, row.move) == (moves.beat[j], moves.slot[j], tr.MOVE_KINDS[moves.kind[j]])
    assert row.over_speed and not row.over_accel
    cut = float(np.median(amax))
    rep, flagged = tr.limit_report(peaks, valid, moves.beat, moves.slot, moves.kind,
                                   loose.replace(max_joint_accel_rad_s2=cut))
    assert rep["moves_over_accel_limit"] == int((amax > cut).sum()) == len(flagged)
    assert rep["peak_joint_speed_rad_s"] == pytest.approx(list(peaks.speed.max(axis=0)))


def test_beat_moves__equal_the_moves_read_back_from_the_event_log():
    _, res, ev = _run("single", beats=2)
    moves = tr.moves_from_events(ev, SCENE)
    fn = jax.jit(jax.vmap(tr.beat_moves, in_axes=(0, None)))
    starts, ends, valid = (np.asarray(x) for x in fn(res.events, jnp.asarray(SCENE.start_xy_mm)))
    n2 = starts.shape[1]
    assert valid.sum() == len(moves.kind)
    # moves of a beat: pick 0, place 0, pick 1, ... (slot order = time order)
    slot = np.repeat(np.arange(n2 // 2), 2)
    kind = np.tile([0, 1], n2 // 2)
    for k in range(2):
        sel = valid[k]
        ref = moves.beat == k
        np.testing.assert_array_equal(slot[sel], moves.slot[ref])
        np.testing.assert_array_equal(kind[sel], moves.kind[ref])
        np.testing.assert_allclose(starts[k][sel], moves.start_xy[ref], atol=1e-9)
        np.testing.assert_allclose(ends[k][sel], moves.end_xy[ref], atol=1e-9)


def test_cli__trajectory_workspace_and_joint_report_end_to_end(tmp_path, capsys):
    from deltasort_jax.cli.main import main

    ev, out, fig, wsfig = (tmp_path / n for n in ("ev.csv", "traj.csv", "fig.png", "ws.png"))
    assert main(["simulate", "--beats", "1", "--policy", "greedy", "--events", str(ev)]) == 0
    capsys.readouterr()
    assert main(["trajectory", "--events", str(ev), "--out", str(out), "--dt", "0.004",
                 "--figure", str(fig), "--beat", "0", "--slot", "3", "--json"]) == 0
    rep = json.loads(capsys.readouterr().out)
    df = pd.read_csv(out)
    assert len(df) == rep["samples"] and list(df.columns) == list(tr.TRAJECTORY_COLUMNS)
    assert rep["moves"] == 120 and fig.stat().st_size > 10_000
    assert main(["workspace", "--json", "--grid", "11", "--figure", str(wsfig)]) == 0
    ws = json.loads(capsys.readouterr().out)
    assert ws["work_z_mm"] == SCENE.work_z_mm and ws["band"]["reachable_fraction"] == 1.0
    assert wsfig.stat().st_size > 10_000
    # the batched report over random beats equals the report of the same beat's log
    flagged = tmp_path / "flagged.csv"
    assert main(["joint-report", "--beats", "1", "--policy", "greedy", "--json", "--flagged", str(flagged)]) == 0
    jr = json.loads(capsys.readouterr().out)
    assert jr["moves"] == 120 and jr["moves_unreachable"] == 0
    assert len(pd.read_csv(flagged)) == jr["moves_flagged"]
    assert main(["joint-report", "--events", str(ev), "--json"]) == 0
    je = json.loads(capsys.readouterr().out)
    assert je["moves"] == 120 and je["moves_flagged"] == jr["moves_flagged"]
    for key in ("peak_joint_speed_rad_s", "peak_joint_accel_rad_s2"):
        np.testing.assert_allclose(je[key], jr[key], rtol=1e-6)
    assert je["per_move_peak_accel_rad_s2"]["mean"] == pytest.approx(jr["per_move_peak_accel_rad_s2"]["mean"],
                                                                     rel=1e-6)
    # user errors: exit code 2 and a message naming the parameter
    assert main(["trajectory", "--events", str(ev), "--out", str(out), "--dt", "0"]) == 2
    assert "dt must be" in capsys.readouterr().err
    assert main(["trajectory", "--events", str(ev), "--out", str(out), "--figure", str(fig)]) == 2
    assert "--beat" in capsys.readouterr().err
    assert main(["joint-report", "--beats", "2", "--policy", "ga"]) == 2
    assert "policy" in capsys.readouterr().err
    assert main(["trajectory", "--events", str(tmp_path / "none.csv"), "--out", str(out)]) == 2
    assert "not found" in capsys.readouterr().err


def test_event_logs_of_any_length__reuse_one_compiled_program():
    _, _, ev = _run("single", beats=2)
    moves = tr.moves_from_events(ev, SCENE)
    short = tr.Moves(*(f[:7] for f in moves))
    tr.sample_moves(short, SCENE, 0.01)
    tr.events_peaks(short, SCENE, 64)
    programs = lambda: (programs_compiled(tr.joint_sample), programs_compiled(tr.move_peaks_fn(64)))
    sizes = programs()
    tr.sample_moves(moves, SCENE, 0.003)
    tr.events_peaks(moves, SCENE, 64)
    assert programs() == sizes
