"""Random layouts (the fixed convention of docs/model.md#random-layouts) and the layout CSV
(docs/formats.md#layout-csv)."""

from __future__ import annotations

import jax
import numpy as np
import pandas as pd
import pytest

from deltasort_jax.engine.simulate import check_layout
from deltasort_jax.model.layouts import random_beats, random_layouts, read_layout_csv, write_layout_csv
from deltasort_jax.model.scene import Scene

SCENE = Scene()
L = SCENE.beat_length_mm


def test_random_beats__single_beats_lie_in_the_upstream_beat_and_the_item_band():
    lay = np.asarray(random_beats(jax.random.PRNGKey(0), SCENE, 50, dtype=np.float64))
    assert lay.shape == (50, SCENE.items_per_beat, 2) and lay.dtype == np.float64
    x, y = lay[..., 0], lay[..., 1]
    assert np.all(x >= SCENE.x_max_mm - L) and np.all(x <= SCENE.x_max_mm)
    assert np.all(y >= SCENE.belt_y_min_mm) and np.all(y <= SCENE.belt_y_max_mm)
    assert np.all(np.diff(x, axis=1) >= 0)  # numbered by x ascending
    # uniform: the mean over 3000 items is near the band's middle
    assert abs(x.mean() - (SCENE.x_max_mm - L / 2)) < 5.0
    assert abs(y.mean() - 0.5 * (SCENE.belt_y_min_mm + SCENE.belt_y_max_mm)) < 8.0
    check_layout(lay, SCENE, "single")


def test_random_beats__stream_puts_beat_k_k_beat_lengths_upstream():
    lay = np.asarray(random_beats(jax.random.PRNGKey(1), SCENE, 6, stream=True, dtype=np.float64))
    for k in range(6):
        x = lay[k, :, 0]
        assert np.all(x >= SCENE.x_max_mm - L + k * L) and np.all(x <= SCENE.x_max_mm + k * L)
    flat = lay[..., 0].ravel()
    assert np.all(np.diff(flat) >= 0)  # whole stream numbered by x ascending
    check_layout(lay, SCENE, "continuous")
    with pytest.raises(ValueError, match="x_max_mm"):
        check_layout(lay, SCENE, "single")  # later beats have not entered yet


def test_random_beats__float32_and_float64_draw_the_same_layout():
    a = np.asarray(random_beats(jax.random.PRNGKey(2), SCENE, 5, dtype=np.float32))
    b = np.asarray(random_beats(jax.random.PRNGKey(2), SCENE, 5, dtype=np.float64))
    assert a.dtype == np.float32 and b.dtype == np.float64
    np.testing.assert_allclose(a, b, atol=1e-3)


def test_random_layouts__layout_i_is_random_beats_of_fold_in_i():
    key = jax.random.PRNGKey(3)
    many = np.asarray(random_layouts(key, SCENE, 4, 3, True, dtype=np.float64))
    assert many.shape == (4, 3, SCENE.items_per_beat, 2)
    for i in range(4):
        one = np.asarray(random_beats(jax.random.fold_in(key, i), SCENE, 3, True, dtype=np.float64))
        np.testing.assert_array_equal(many[i], one)
    assert not np.any(many[0] == many[1])


# ---------------------------------------------------------------------------------
# CSV
# ---------------------------------------------------------------------------------
def test_layout_csv__round_trip(tmp_path):
    lay = np.asarray(random_beats(jax.random.PRNGKey(4), SCENE, 3, stream=True, dtype=np.float64))
    path = tmp_path / "layout.csv"
    write_layout_csv(path, lay)
    df = pd.read_csv(path)
    assert list(df.columns) == ["item", "x_mm", "y_mm"]
    assert df["item"].tolist() == list(range(3 * SCENE.items_per_beat))
    back = read_layout_csv(path, SCENE)
    np.testing.assert_allclose(back, lay, atol=1e-6)


def test_layout_csv__items_are_renumbered_by_x_within_a_beat(tmp_path):
    lay = np.asarray(random_beats(jax.random.PRNGKey(5), SCENE, 2, dtype=np.float64))
    shuffled = lay[:, ::-1]
    path = tmp_path / "rev.csv"
    write_layout_csv(path, shuffled)
    np.testing.assert_allclose(read_layout_csv(path, SCENE), lay, atol=1e-6)


def _write(path, text):
    path.write_text(text)
    return path


def _csv_rows(n, bad_row=None, bad_value=None):
    rows = ["item,x_mm,y_mm"]
    for i in range(n):
        x, y = 250.0 + i, -200.0
        row = f"{i},{x},{y}"
        if i == bad_row:
            row = f"{i},{bad_value},{y}"
        rows.append(row)
    return "\n".join(rows) + "\n"


def test_layout_csv__missing_column_is_named(tmp_path):
    path = _write(tmp_path / "a.csv", "item,x_mm\n0,1.0\n")
    with pytest.raises(ValueError, match="y_mm"):
        read_layout_csv(path, SCENE)


@pytest.mark.parametrize("value", ["", "nan", "abc"])
def test_layout_csv__nan_missing_or_non_numeric_value_names_its_row(tmp_path, value):
    path = _write(tmp_path / "b.csv", _csv_rows(60, bad_row=17, bad_value=value))
    with pytest.raises(ValueError, match="row 17 .*non-numeric"):
        read_layout_csv(path, SCENE)


def test_layout_csv__partial_beat_and_gaps_are_errors(tmp_path):
    with pytest.raises(ValueError, match="items_per_beat"):
        read_layout_csv(_write(tmp_path / "c.csv", _csv_rows(59)), SCENE)
    text = _csv_rows(60).replace("\n5,", "\n61,")
    with pytest.raises(ValueError, match="item"):
        read_layout_csv(_write(tmp_path / "d.csv", text), SCENE)
    with pytest.raises(ValueError, match="not found"):
        read_layout_csv(tmp_path / "nope.csv", SCENE)


def test_layout_csv__items_off_the_belt_are_rejected_by_check_layout(tmp_path):
    text = _csv_rows(60).replace("\n9,259.0,-200.0", "\n9,259.0,-390.0")
    lay = read_layout_csv(_write(tmp_path / "e.csv", text), SCENE)
    with pytest.raises(ValueError, match="belt_y_min_mm"):
        check_layout(lay, SCENE, "single")
