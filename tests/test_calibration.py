"""Calibration search of the open scene parameters (deltasort_jax.studies.calibration)."""

from __future__ import annotations

import numpy as np
import pytest

from deltasort_jax.model.scene import ORDERS, box_slots, load_scene
from deltasort_jax.studies import calibration as cal

SCENE = load_scene()


@pytest.mark.parametrize("grid", cal.GRIDS[:4])
@pytest.mark.parametrize("fill", cal.FILLS)
def test_slot_pattern__by_rows_from_the_belt_side_is_the_scenes_box_numbering(grid, fill):
    rows, cols = grid
    for order in ORDERS:
        pat = cal.slot_pattern(rows, cols, "rows", 0, fill, order)
        ref = box_slots((10.0, 20.0), rows, cols, 30.0, 40.0, fill, order)
        np.testing.assert_allclose((10.0, 20.0) + pat * (30.0, 40.0), ref)


def test_slot_pattern__columns_progress_along_the_belt_and_order_2_reverses_the_lines():
    p1 = cal.slot_pattern(6, 10, "columns", 0, "raster", "bottom_to_top")
    p2 = cal.slot_pattern(6, 10, "columns", 0, "raster", "top_to_bottom")
    assert np.all(np.diff(p1[::6, 0]) > 0)  # column by column in +x (downstream first)
    assert np.all(np.diff(p2[::6, 0]) < 0)
    assert sorted(map(tuple, p1)) == sorted(map(tuple, p2))  # same slots, other numbering


def test_encode_decode__round_trips_the_default_scene():
    c = cal.encode_scene(SCENE)
    phys = cal.decode(c, SCENE.h_mm)
    sc = cal.candidate_scene(phys, 0, SCENE, name="paper")
    for key in ("a_max_mm_s2", "corner_radius_mm", "pick_dwell_s", "place_dwell_s", "belt_y_min_mm",
                "belt_y_max_mm", "box_pitch_x_mm", "box_pitch_y_mm"):
        assert getattr(sc, key) == pytest.approx(getattr(SCENE, key), rel=1e-9, abs=1e-9)
    np.testing.assert_allclose(sc.box_center_xy_mm, SCENE.box_center_xy_mm, atol=1e-9)
    np.testing.assert_allclose(sc.start_xy_mm, SCENE.start_xy_mm, atol=1e-9)
    for order in ORDERS:
        np.testing.assert_allclose(sc.slots(order), SCENE.slots(order), atol=1e-9)


def test_random_candidates__decode_to_valid_scenes_inside_the_stated_bounds():
    rng = np.random.default_rng(0)
    c = cal.random_candidates(rng, 64)
    phys = cal.decode(c, SCENE.h_mm)
    g = cal.G_MM_S2
    assert np.all((phys["a_max_mm_s2"] >= 2 * g - 1e-6) & (phys["a_max_mm_s2"] <= 15 * g + 1e-6))
    assert np.all((phys["corner_radius_mm"] >= 0) & (phys["corner_radius_mm"] <= SCENE.h_mm))
    for k in ("pick_dwell_s", "place_dwell_s"):
        assert np.all((phys[k] >= 0) & (phys[k] <= 0.1))
    for i in range(len(c)):
        sc = cal.candidate_scene(phys, i, SCENE)  # validates (workspace, slots, ...)
        belt_hi = phys["belt_lower_edge_mm"][i] + cal.BELT_WIDTH_MM
        assert phys["belt_lower_edge_mm"][i] >= SCENE.y_min_mm - 1e-9
        assert sc.belt_y_min_mm >= phys["belt_lower_edge_mm"][i] - 1e-9 and sc.belt_y_max_mm <= belt_hi + 1e-9
        for order in ORDERS:
            slots = sc.slots(order)
            half = np.array([sc.box_pitch_x_mm, sc.box_pitch_y_mm]) / 2
            assert slots.shape == (60, 2)
            assert np.all(slots - half >= [SCENE.x_min_mm - 1e-9, belt_hi - 1e-9])  # above the belt
            assert np.all(slots + half <= [SCENE.x_max_mm + 1e-9, SCENE.y_max_mm + 1e-9])
        np.testing.assert_allclose(cal.candidate_slots(phys, i, "bottom_to_top"), sc.slots("bottom_to_top"))


def test_score_of__is_zero_on_the_targets_and_weights_by_sigma():
    t = cal.paper_targets()
    assert t["FS1"]["mean"] == pytest.approx(28.03) and t["GRS2"]["sd"] == pytest.approx(0.26)
    assert t["FS2"]["delta"] == pytest.approx(28.00 - 28.19)
    stats = {s: {k: np.array([t[s][k]]) for k in ("mean", "sd", "delta")} for s in cal.STRATS}
    score, res = cal.score_of(stats, t)
    assert score[0] == pytest.approx(0.0) and res.shape == (1, 12)
    stats["GRS1"]["mean"] = stats["GRS1"]["mean"] + cal.SIGMA["mean"]
    assert cal.score_of(stats, t)[0][0] == pytest.approx(1.0)


def test_presets__paper_fit_loads_by_name():
    fit = load_scene("paper_fit")
    assert fit.name == "paper_fit"
    assert fit.h_mm == SCENE.h_mm and fit.v_max_mm_s == SCENE.v_max_mm_s  # Table 1 unchanged
