"""Scene: validation errors that name the parameter, the keys of docs/formats.md#resolved-scene,
and the TOML round trip."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from deltasort_jax.engine.policies import check_policy
from deltasort_jax.engine.simulate import check_layout
from deltasort_jax.model.scene import ORDERS, Scene, load_scene, make_params

INTERFACE_KEYS = {
    "x_min_mm", "x_max_mm", "y_min_mm", "y_max_mm", "belt_y_min_mm", "belt_y_max_mm",
    "v_max_mm_s", "a_max_mm_s2", "h_mm", "corner_radius_mm", "pick_dwell_s", "place_dwell_s",
    "start_xy_mm", "slots_mm", "items_per_beat", "beat_length_mm", "lambda", "f_unit",
    # the robot (docs/formats.md#frame-conventions)
    "active_arm_mm", "slave_arm_mm", "base_radius_mm", "plate_radius_mm", "work_z_mm",
}


def _toml_value(v):
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, float, str, list)):
        return json.dumps(v)  # numbers, strings and nested lists of numbers are TOML too
    raise TypeError(type(v))


def write_scene_toml(path, mapping):
    """A minimal TOML writer for the scene's flat keys and the slots_mm table."""
    lines, tables = [], []
    for key, value in mapping.items():
        if isinstance(value, dict):
            tables.append((key, value))
        else:
            lines.append(f"{key} = {_toml_value(value)}")
    for name, table in tables:
        lines.append(f"\n[{name}]")
        lines.extend(f"{k} = {_toml_value(v)}" for k, v in table.items())
    path.write_text("\n".join(lines) + "\n")
    return path


# ---------------------------------------------------------------------------------
# interface keys and round trip
# ---------------------------------------------------------------------------------
def test_scene_to_dict__has_the_interface_keys_and_both_orders():
    d = Scene().to_dict()
    assert INTERFACE_KEYS <= set(d)
    assert set(d["slots_mm"]) == set(ORDERS)
    for order in ORDERS:
        assert np.asarray(d["slots_mm"][order]).shape == (d["items_per_beat"], 2)
    assert d["items_per_beat"] == 60 and d["beat_length_mm"] == 200.0
    assert d["lambda"] == Scene().lambda_ and d["f_unit"] == "m"
    json.loads(Scene().to_json())  # serialisable


def test_fill_orders__bottom_to_top_starts_nearest_the_belt():
    s = Scene()
    b2t, t2b = s.slots("bottom_to_top"), s.slots("top_to_bottom")
    assert b2t[0, 1] == b2t[:, 1].min() and t2b[0, 1] == t2b[:, 1].max()
    assert sorted(map(tuple, b2t)) == sorted(map(tuple, t2b))  # same slots, other order


@pytest.mark.parametrize("changes", [
    {},
    {"a_max_mm_s2": 80000.5, "lambda_": 12.5, "f_unit": "mm", "box_fill": "serpentine",
     "corner_radius_mm": 0.0, "start_xy_mm": (-100.0, 150.0), "belt_speed_mm_s": 8.5},
])
def test_scene_toml__written_from_to_dict_loads_back_equal(tmp_path, changes):
    scene = Scene().replace(**changes)
    path = write_scene_toml(tmp_path / "scene.toml", scene.to_dict())
    loaded = load_scene(path)
    assert loaded.to_dict() == scene.to_dict()
    for order in ORDERS:
        np.testing.assert_array_equal(loaded.slots(order), scene.slots(order))
    # every field but the (now explicit) slot lists is equal
    assert loaded.replace(slots_override_mm=()) == scene


def test_scene_toml__partial_file_overrides_only_its_keys(tmp_path):
    path = tmp_path / "s.toml"
    path.write_text('h_mm = 120.0\nlambda = 7.0\nname = "low"\n')
    s = load_scene(path)
    assert (s.h_mm, s.lambda_, s.name) == (120.0, 7.0, "low")
    assert s.a_max_mm_s2 == Scene().a_max_mm_s2


# ---------------------------------------------------------------------------------
# validation errors name the parameter
# ---------------------------------------------------------------------------------
def test_make_params__negative_belt_speed_names_belt_speed():
    with pytest.raises(ValueError, match="belt_speed_mm_s"):
        make_params(Scene(), belt_speed_mm_s=-1.0)
    with pytest.raises(ValueError, match="belt_speed_mm_s"):
        Scene(belt_speed_mm_s=-0.5).validate()
    with pytest.raises(ValueError, match="belt_speed_mm_s"):
        make_params(Scene(), belt_speed_mm_s=np.array([7.0, math.nan]))


def test_make_params__belt_speed_above_the_contraction_limit_is_rejected():
    s = Scene()
    make_params(s, belt_speed_mm_s=s.max_belt_speed_mm_s)
    with pytest.raises(ValueError, match="belt_speed_mm_s"):
        make_params(s, belt_speed_mm_s=s.max_belt_speed_mm_s * 1.01)


@pytest.mark.parametrize("a_max", [0.0, -5.0])
def test_scene__nonpositive_a_max_names_a_max(a_max):
    with pytest.raises(ValueError, match="a_max_mm_s2"):
        Scene().replace(a_max_mm_s2=a_max)
    with pytest.raises(ValueError, match="a_max_mm_s2"):
        make_params(Scene(), a_max_mm_s2=a_max)


def test_scene__corner_radius_above_h_names_corner_radius():
    with pytest.raises(ValueError, match="corner_radius_mm"):
        Scene().replace(corner_radius_mm=151.0)
    with pytest.raises(ValueError, match="corner_radius_mm"):
        Scene().replace(corner_radius_mm=-1.0)


def test_scene_toml__slot_outside_the_workspace_names_slots_mm(tmp_path):
    slots = Scene().slots("bottom_to_top").tolist()
    slots[7] = [450.0, 0.0]
    path = write_scene_toml(tmp_path / "bad.toml", {"slots_mm": {"bottom_to_top": slots}})
    with pytest.raises(ValueError, match=r"slots_mm\['bottom_to_top'\]\[7\]"):
        load_scene(path)


def test_scene_toml__wrong_number_of_slots_names_slots_mm(tmp_path):
    slots = Scene().slots("top_to_bottom").tolist()[:59]
    path = write_scene_toml(tmp_path / "bad.toml", {"slots_mm": {"top_to_bottom": slots}})
    with pytest.raises(ValueError, match="slots_mm"):
        load_scene(path)


def test_scene_toml__unknown_key_wrong_type_and_bad_syntax_are_errors(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("hh_mm = 1.0\n")
    with pytest.raises(ValueError, match="hh_mm"):
        load_scene(bad)
    bad.write_text('h_mm = "tall"\n')
    with pytest.raises(ValueError, match="h_mm"):
        load_scene(bad)
    bad.write_text("h_mm = = 1\n")
    with pytest.raises(ValueError, match="TOML"):
        load_scene(bad)
    with pytest.raises(ValueError, match="scene"):
        load_scene(tmp_path / "missing.toml")


def test_unknown_order_names_order():
    with pytest.raises(ValueError, match="order"):
        make_params(Scene(), "left_to_right")
    with pytest.raises(ValueError, match="order"):
        Scene().slots("diagonal")


def test_unknown_policy_names_policy():
    assert check_policy("greedy") == "greedy"
    with pytest.raises(ValueError, match="policy"):
        check_policy("best_first")


def test_check_layout__wrong_beat_size_names_items_per_beat():
    lay = np.zeros((2, 59, 2))
    lay[..., 1] = -200.0
    with pytest.raises(ValueError, match="items_per_beat"):
        check_layout(lay, Scene(), "single")


def test_check_layout__nan_off_belt_and_bad_mode_are_errors():
    scene = Scene()
    good = np.stack([np.linspace(250.0, 390.0, 60), np.full(60, -200.0)], axis=-1)[None]
    check_layout(good, scene, "single")
    nan = good.copy()
    nan[0, 3, 0] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        check_layout(nan, scene, "single")
    off = good.copy()
    off[0, 5, 1] = 0.0  # beyond belt_y_max_mm = -75
    with pytest.raises(ValueError, match="belt_y_max_mm"):
        check_layout(off, scene, "single")
    with pytest.raises(ValueError, match="mode"):
        check_layout(good, scene, "sideways")
