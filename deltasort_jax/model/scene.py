"""The work scene: Table 1 of the paper plus every open parameter of the model.

Two objects come out of a scene:

* :class:`Scene` -- a frozen dataclass of plain Python numbers, loaded from TOML,
  validated eagerly (errors name the parameter and its allowed range), printed as
  JSON by ``deltasort scene --json`` (keys in ``docs/formats.md#resolved-scene``).
* :class:`Params` -- a ``NamedTuple`` of arrays that the jitted simulator takes as a
  *traced* argument. Everything a sweep varies (belt speed, lambda, a_max, dwells,
  even the slot coordinates) lives here, so sweeping it never recompiles. Shapes
  (items per beat, number of beats, policy, mode) are static and live elsewhere.

Open parameters of the paper (see README, "Model choices") each have a named field
with its unit in the name.
"""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np
import tomllib

from .delta import check_band_reachable
from .motion import accel_phase_time, contraction_slope

ORDERS = ("bottom_to_top", "top_to_bottom")
BOX_FILLS = ("raster", "serpentine")
F_UNITS = {"mm": 1.0, "m": 1000.0}

# Finite ranges of the scene's numbers (docs/formats.md#resolved-scene). They keep every
# value, and every product the motion law and the kinematics form from them (v_max^2,
# a_max t^2, arm lengths squared, lambda * f), far inside float32 (|x| < 3.4e38), the
# simulator's default compute dtype.
MAX_LENGTH_MM = 1e5  # 100 m: the bound of every coordinate and length of a scene, mm
# name -> (low, high, low included?); the units are in the names
SCENE_RANGES: dict[str, tuple[float, float, bool]] = {
    "belt_width_mm": (0.0, MAX_LENGTH_MM, False),
    "h_mm": (0.0, MAX_LENGTH_MM, False),
    "v_max_mm_s": (0.0, 1e5, False),  # 100 m/s
    "a_max_mm_s2": (0.0, 1e8, False),  # about 10^4 g
    "active_arm_mm": (0.0, MAX_LENGTH_MM, False),
    "slave_arm_mm": (0.0, MAX_LENGTH_MM, False),
    "base_radius_mm": (0.0, MAX_LENGTH_MM, False),
    "plate_radius_mm": (0.0, MAX_LENGTH_MM, False),
    "pick_dwell_s": (0.0, 3600.0, True),
    "place_dwell_s": (0.0, 3600.0, True),
    "item_density_per_m": (0.0, 1e6, False),
    "box_pitch_x_mm": (0.0, MAX_LENGTH_MM, False),
    "box_pitch_y_mm": (0.0, MAX_LENGTH_MM, False),
    "lambda_": (0.0, 1e9, True),
    "f_offset": (0.0, 1e6, False),
    "max_joint_speed_rad_s": (0.0, 1e7, False),
    "max_joint_accel_rad_s2": (0.0, 1e10, False),
    # the front end (docs/model.md#the-front-end)
    "item_diameter_mm": (0.0, 1000.0, True),
    "camera_trigger_mm": (0.0, MAX_LENGTH_MM, False),
    "encoder_resolution_mm": (0.0, 1000.0, True),
    "detect_prob": (0.0, 1.0, True),
    "detect_sigma_mm": (0.0, 1000.0, True),
    "frame_latency_s": (0.0, 3600.0, True),
    "filter_tol_mm": (0.0, 1000.0, True),
    "grip_tol_mm": (0.0, 1000.0, True),
    "lookahead_mm": (0.0, MAX_LENGTH_MM, True),
}
# coordinates: |value| <= MAX_LENGTH_MM (work_z_mm also < 0: below the base)
COORDINATE_KEYS = ("x_min_mm", "x_max_mm", "y_min_mm", "y_max_mm", "belt_y_min_mm", "belt_y_max_mm",
                   "start_xy_mm", "box_center_xy_mm", "work_z_mm", "camera_fov_x_min_mm",
                   "camera_fov_x_max_mm")


@dataclasses.dataclass(frozen=True)
class Scene:
    """All numbers of one work scene. Units are in the field names.

    The defaults are the calibrated ``paper`` preset (see ``experiments/calibrate.py``).
    """

    name: str = "paper"
    # --- Table 1 -----------------------------------------------------------------
    x_min_mm: float = -400.0
    x_max_mm: float = 400.0
    y_min_mm: float = -400.0
    y_max_mm: float = 400.0
    belt_width_mm: float = 350.0
    h_mm: float = 150.0
    v_max_mm_s: float = 5000.0
    items_per_beat: int = 60
    active_arm_mm: float = 325.0
    slave_arm_mm: float = 800.0
    base_radius_mm: float = 150.0
    plate_radius_mm: float = 51.0
    # --- open parameters (docs/model.md#open-parameters) ---------------------------
    # a_max is calibrated so that FS1's mean beat time at 7 mm/s is 28.0 s.
    a_max_mm_s2: float = 88932.1
    corner_radius_mm: float = 100.0
    pick_dwell_s: float = 0.025
    place_dwell_s: float = 0.025
    start_xy_mm: tuple[float, float] = (0.0, 0.0)
    # belt: physically y in [belt_y_min - margin, belt_y_max + margin]; items lie in
    # [belt_y_min_mm, belt_y_max_mm] (the "item band", margins already removed).
    belt_y_min_mm: float = -375.0
    belt_y_max_mm: float = -75.0
    item_density_per_m: float = 300.0
    # box: a rows x cols grid centred at box_center_xy_mm; rows run along x.
    box_center_xy_mm: tuple[float, float] = (0.0, 200.0)
    box_rows: int = 6
    box_cols: int = 10
    box_pitch_x_mm: float = 40.0
    box_pitch_y_mm: float = 40.0
    box_fill: str = "raster"
    # explicit slot lists override the box grid: order name -> ((x, y), ...)
    slots_override_mm: tuple = ()
    # cost function, eqs. 11-12
    lambda_: float = 100.0
    f_unit: str = "m"
    f_offset: float = 0.2
    # default belt speed of the CLI
    belt_speed_mm_s: float = 7.0
    # Delta robot kinematics: working plane height and joint limits
    work_z_mm: float = -750.0
    max_joint_speed_rad_s: float = 31.4
    max_joint_accel_rad_s2: float = 1500.0
    # the front end of Fig. 4 (docs/model.md#the-front-end): items are discs of this
    # diameter; the camera sees x in [camera_fov_x_min_mm, camera_fov_x_max_mm] (the
    # recognition area CDEF, upstream of x_max, across the whole belt) every
    # camera_trigger_mm of belt travel counted in encoder pulses of
    # encoder_resolution_mm; each item wholly in view is detected with detect_prob,
    # its position with Gaussian noise detect_sigma_mm (x and y); positions reach the
    # controller frame_latency_s after the exposure; detections within filter_tol_mm
    # of a track join it; a pick succeeds when the item is within grip_tol_mm of
    # where the gripper goes. Only `--vision` runs use them (perfect sensing else).
    item_diameter_mm: float = 20.0
    camera_fov_x_min_mm: float = 450.0
    camera_fov_x_max_mm: float = 650.0
    camera_trigger_mm: float = 40.0
    encoder_resolution_mm: float = 0.05
    detect_prob: float = 0.99
    detect_sigma_mm: float = 0.5
    frame_latency_s: float = 0.05
    filter_tol_mm: float = 8.0
    grip_tol_mm: float = 5.0
    # how far upstream of x_max a look-ahead planner may see items, mm (0: only the
    # items of the beat being filled)
    lookahead_mm: float = 0.0

    # ----------------------------------------------------------------------------
    @property
    def beat_length_mm(self) -> float:
        """Belt length that one beat occupies: items_per_beat / density."""
        return self.items_per_beat / (self.item_density_per_m / 1000.0)

    @property
    def f_unit_mm(self) -> float:
        return F_UNITS[self.f_unit]

    @property
    def accel_time_s(self) -> float:
        """T_a: duration of the acceleration phase to v_max (eq. 19 fixed), s
        (:func:`deltasort_jax.model.motion.accel_phase_time`)."""
        return accel_phase_time(self.v_max_mm_s, self.a_max_mm_s2)

    @property
    def max_belt_speed_mm_s(self) -> float:
        """Largest belt speed for which the interception equation (eq. 9) is a
        contraction with factor <= 1/2 (unique pick time, fast Newton): ``0.5 / L``
        with L of :func:`deltasort_jax.model.motion.contraction_slope`, mm/s."""
        return 0.5 / contraction_slope(self.v_max_mm_s, self.a_max_mm_s2, self.h_mm)

    def slots(self, order: str) -> np.ndarray:
        """Slot coordinates (items_per_beat, 2) in mm, in fill order."""
        check_order(order)
        override = dict(self.slots_override_mm)
        if order in override:
            return np.asarray(override[order], dtype=np.float64).reshape(-1, 2)
        return box_slots(
            self.box_center_xy_mm, self.box_rows, self.box_cols,
            self.box_pitch_x_mm, self.box_pitch_y_mm, self.box_fill, order,
        )

    def replace(self, **changes: Any) -> Scene:
        scene = dataclasses.replace(self, **changes)
        scene.validate()
        return scene

    # ----------------------------------------------------------------------------
    def validate(self) -> Scene:
        """Raise ``ValueError`` naming the first bad parameter and its allowed range."""
        _finite(self)
        if not self.x_min_mm < self.x_max_mm:
            raise ValueError(f"x_min_mm must be < x_max_mm, got {self.x_min_mm} >= {self.x_max_mm}")
        if not self.y_min_mm < self.y_max_mm:
            raise ValueError(f"y_min_mm must be < y_max_mm, got {self.y_min_mm} >= {self.y_max_mm}")
        _positive("h_mm", self.h_mm)
        _positive("v_max_mm_s", self.v_max_mm_s)
        _positive("a_max_mm_s2", self.a_max_mm_s2)
        if not 0.0 <= self.corner_radius_mm <= self.h_mm:
            raise ValueError(
                f"corner_radius_mm must be in [0, h_mm={self.h_mm}], got {self.corner_radius_mm}"
            )
        for name in ("pick_dwell_s", "place_dwell_s"):
            if getattr(self, name) < 0:
                raise ValueError(f"{name} must be >= 0 s, got {getattr(self, name)}")
        if not (isinstance(self.items_per_beat, int) and 1 <= self.items_per_beat <= 1000):
            raise ValueError(f"items_per_beat must be an integer in [1, 1000], got {self.items_per_beat}")
        _positive("item_density_per_m", self.item_density_per_m)
        if self.box_fill not in BOX_FILLS:
            raise ValueError(f"box_fill must be one of {BOX_FILLS}, got {self.box_fill!r}")
        if self.f_unit not in F_UNITS:
            raise ValueError(f"f_unit must be one of {tuple(F_UNITS)}, got {self.f_unit!r}")
        if self.f_offset <= 0:
            raise ValueError(f"f_offset must be > 0 (in f_unit), got {self.f_offset}")
        if self.lambda_ < 0:
            raise ValueError(f"lambda must be >= 0, got {self.lambda_}")
        _in_ranges(self)
        if self.beat_length_mm > self.x_max_mm - self.x_min_mm:
            raise ValueError(
                f"beat_length_mm = items_per_beat / density = {self.beat_length_mm} mm must fit "
                f"in the workspace length {self.x_max_mm - self.x_min_mm} mm"
            )
        if not self.y_min_mm <= self.belt_y_min_mm < self.belt_y_max_mm <= self.y_max_mm:
            raise ValueError(
                f"belt_y_min_mm < belt_y_max_mm must lie in [y_min_mm, y_max_mm] = "
                f"[{self.y_min_mm}, {self.y_max_mm}], got [{self.belt_y_min_mm}, {self.belt_y_max_mm}]"
            )
        check_belt_speed(self.belt_speed_mm_s, self)
        if not (self.x_min_mm <= self.start_xy_mm[0] <= self.x_max_mm
                and self.y_min_mm <= self.start_xy_mm[1] <= self.y_max_mm):
            raise ValueError(f"start_xy_mm must lie inside the workspace, got {list(self.start_xy_mm)}")
        _check_front_end(self)
        for key in dict(self.slots_override_mm):
            check_order(key)
        for order in ORDERS:
            if self.box_rows * self.box_cols != self.items_per_beat and order not in dict(
                self.slots_override_mm
            ):
                raise ValueError(
                    f"box_rows * box_cols = {self.box_rows * self.box_cols} must equal "
                    f"items_per_beat = {self.items_per_beat} (the number of slots)"
                )
            slots = self.slots(order)
            if slots.shape != (self.items_per_beat, 2):
                raise ValueError(
                    f"slots_mm[{order!r}] must hold items_per_beat = {self.items_per_beat} slots, "
                    f"got {slots.shape[0]}"
                )
            _distinct_slots(order, slots)
            outside = ~((slots[:, 0] >= self.x_min_mm) & (slots[:, 0] <= self.x_max_mm)
                        & (slots[:, 1] >= self.y_min_mm) & (slots[:, 1] <= self.y_max_mm))
            if outside.any():
                i = int(np.argmax(outside))
                raise ValueError(
                    f"slots_mm[{order!r}][{i}] = {slots[i].tolist()} lies outside the workspace "
                    f"x in [{self.x_min_mm}, {self.x_max_mm}], y in [{self.y_min_mm}, {self.y_max_mm}]"
                )
        return self

    # ----------------------------------------------------------------------------
    def to_dict(self) -> dict[str, Any]:
        """The resolved scene with the keys of ``docs/formats.md#resolved-scene``."""
        out: dict[str, Any] = {}
        for f in dataclasses.fields(self):
            if f.name in ("slots_override_mm", "lambda_"):
                continue
            v = getattr(self, f.name)
            out[f.name] = list(v) if isinstance(v, tuple) else v
        out["lambda"] = self.lambda_
        out["beat_length_mm"] = self.beat_length_mm
        out["accel_time_s"] = self.accel_time_s
        out["max_belt_speed_mm_s"] = self.max_belt_speed_mm_s
        out["slots_mm"] = {o: self.slots(o).tolist() for o in ORDERS}
        return out

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), indent=2)


_DERIVED_KEYS = {"beat_length_mm", "accel_time_s", "max_belt_speed_mm_s"}


def _finite(scene: Scene) -> None:
    for f in dataclasses.fields(scene):
        v = getattr(scene, f.name)
        vals = v if isinstance(v, tuple) and f.name != "slots_override_mm" else (v,)
        for x in vals:
            if isinstance(x, float) and not math.isfinite(x):
                raise ValueError(f"{f.name} must be finite, got {v}")


def _in_ranges(scene: Scene) -> None:
    """The finite ranges of :data:`SCENE_RANGES` and :data:`COORDINATE_KEYS` (slots are
    checked to lie inside the workspace, hence within the coordinate range, later)."""
    for name, (lo, hi, lo_included) in SCENE_RANGES.items():
        v = getattr(scene, name)
        if not ((lo <= v if lo_included else lo < v) and v <= hi):
            key = "lambda" if name == "lambda_" else name
            raise ValueError(f"{key} must be in {'[' if lo_included else '('}{lo:g}, {hi:g}], got {v}")
    for name in COORDINATE_KEYS:
        v = getattr(scene, name)
        if any(abs(x) > MAX_LENGTH_MM for x in (v if isinstance(v, tuple) else (v,))):
            raise ValueError(f"{name} must lie in [-{MAX_LENGTH_MM:g}, {MAX_LENGTH_MM:g}] mm, got {v}")
    if not scene.work_z_mm < 0:
        raise ValueError(f"work_z_mm must be < 0 (below the robot's base), got {scene.work_z_mm}")


def _check_front_end(scene: Scene) -> None:
    """The camera's field of view: non-empty, upstream of the workspace, wider than an
    item; the encoder no coarser than the trigger spacing; items that fit the belt."""
    lo, hi = scene.camera_fov_x_min_mm, scene.camera_fov_x_max_mm
    if not lo < hi:
        raise ValueError(f"camera_fov_x_max_mm must be > camera_fov_x_min_mm (an empty field of view), "
                         f"got [{lo}, {hi}]")
    if lo < scene.x_max_mm:
        raise ValueError(f"camera_fov_x_min_mm must be >= x_max_mm = {scene.x_max_mm} (the camera looks "
                         f"upstream of the workspace; items move in -x), got {lo}")
    if hi - lo <= scene.item_diameter_mm:
        raise ValueError(f"camera_fov_x_max_mm - camera_fov_x_min_mm = {hi - lo} mm must be > "
                         f"item_diameter_mm = {scene.item_diameter_mm} (no item fits wholly in view)")
    if scene.encoder_resolution_mm > scene.camera_trigger_mm:
        raise ValueError(f"encoder_resolution_mm must be in [0, camera_trigger_mm = "
                         f"{scene.camera_trigger_mm}], got {scene.encoder_resolution_mm}")
    band = scene.belt_y_max_mm - scene.belt_y_min_mm
    if scene.item_diameter_mm > band:
        raise ValueError(f"item_diameter_mm must be in [0, belt_y_max_mm - belt_y_min_mm = {band}], "
                         f"got {scene.item_diameter_mm}")


def _distinct_slots(order: str, slots: np.ndarray) -> None:
    """Two slots at one point would put two items on top of each other in the box."""
    _, first, counts = np.unique(slots, axis=0, return_index=True, return_counts=True)
    if np.any(counts > 1):
        i = int(first[np.argmax(counts > 1)])
        j = int(np.flatnonzero(np.all(slots == slots[i], axis=1))[1])
        raise ValueError(
            f"slots_mm[{order!r}][{i}] and [{j}] are the same point {slots[i].tolist()}: every slot "
            f"of a box must be distinct (box_pitch_x_mm, box_pitch_y_mm > 0, no repeated slot)"
        )


def _positive(name: str, value: float) -> None:
    if not value > 0:
        raise ValueError(f"{name} must be > 0, got {value}")


def check_order(order: str) -> str:
    if order not in ORDERS:
        raise ValueError(f"order must be one of {ORDERS}, got {order!r}")
    return order


def check_belt_speed(speed: Any, scene: Scene, name: str = "belt_speed_mm_s") -> None:
    s = np.asarray(speed, dtype=np.float64)
    vmax = scene.max_belt_speed_mm_s
    if not np.all(np.isfinite(s)) or np.any(s < 0) or np.any(s > vmax):
        bad = s[~(np.isfinite(s) & (s >= 0) & (s <= vmax))].ravel()[0]
        raise ValueError(f"{name} must be in [0, {vmax:.1f}] mm/s for this scene, got {bad}")


def box_slots(center, rows, cols, pitch_x, pitch_y, fill, order) -> np.ndarray:
    """Slot centres of a rows x cols box, in fill order (Fig. 5).

    Rows run along x (``cols`` slots each) and are stacked along y. ``bottom_to_top``
    (Fig. 5a) fills the row of smallest y first (the row nearest the belt) and moves
    to larger y; ``top_to_bottom`` (Fig. 5b) starts at the row of largest y. Within a
    row slots go in +x ("raster"), or alternate direction row by row ("serpentine").
    """
    cx, cy = center
    xs = cx + (np.arange(cols) - (cols - 1) / 2.0) * pitch_x
    ys = cy + (np.arange(rows) - (rows - 1) / 2.0) * pitch_y
    if order == "top_to_bottom":
        ys = ys[::-1]
    out = []
    for r, y in enumerate(ys):
        row_x = xs[::-1] if (fill == "serpentine" and r % 2 == 1) else xs
        out.extend((x, y) for x in row_x)
    return np.asarray(out, dtype=np.float64)


# ---------------------------------------------------------------------------------
# TOML loading and presets
# ---------------------------------------------------------------------------------
_PRESET_DIR = Path(__file__).resolve().parents[1] / "presets"


def preset_names() -> list[str]:
    return ["paper"] + sorted(p.stem for p in _PRESET_DIR.glob("*.toml") if p.stem != "paper")


# a scene file's tables that describe a line of robots, read by deltasort_jax.runtime.line
# (docs/line.md), not scene parameters
LINE_TABLES = ("robots", "line")


def from_mapping(data: dict[str, Any], base: Scene | None = None) -> Scene:
    """Merge a mapping with the keys of ``scene --json`` into ``base`` and validate."""
    base = base or Scene()
    fields = {f.name: f for f in dataclasses.fields(Scene)}
    changes: dict[str, Any] = {}
    for key, value in data.items():
        if key in _DERIVED_KEYS or key in LINE_TABLES:
            continue
        if key == "lambda":
            key = "lambda_"
        if key == "slots_mm":
            if not isinstance(value, dict):
                raise ValueError("slots_mm must be a table: order name -> list of [x, y]")
            pairs = []
            for order, slots in value.items():
                check_order(order)
                try:
                    arr = np.asarray(slots, dtype=np.float64)
                except (TypeError, ValueError) as exc:
                    raise ValueError(f"slots_mm[{order!r}] must be a list of [x, y] pairs of numbers, "
                                     f"got {slots!r}") from exc
                if arr.ndim != 2 or arr.shape[1] != 2:
                    raise ValueError(f"slots_mm[{order!r}] must be a list of [x, y] pairs")
                pairs.append((order, tuple(map(tuple, arr.tolist()))))
            changes["slots_override_mm"] = tuple(pairs)
            continue
        if key not in fields:
            raise ValueError(f"unknown scene parameter {key!r}")
        default = getattr(base, key)
        if isinstance(default, tuple):
            if not (isinstance(value, (list, tuple)) and len(value) == len(default)
                    and all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in value)):
                raise ValueError(f"{key} must be a list of {len(default)} numbers, got {value!r}")
            value = tuple(float(v) for v in value)
        elif isinstance(default, bool) or isinstance(default, str):
            if not isinstance(value, type(default)):
                raise ValueError(f"{key} must be a {type(default).__name__}, got {value!r}")
        elif isinstance(default, int):
            if not (isinstance(value, int) and not isinstance(value, bool)):
                raise ValueError(f"{key} must be an integer, got {value!r}")
        elif isinstance(default, float):
            if not isinstance(value, (int, float)) or isinstance(value, bool):
                raise ValueError(f"{key} must be a number, got {value!r}")
            value = float(value)
        changes[key] = value
    scene = dataclasses.replace(base, **changes)
    return scene.validate()


def load_scene(path_or_name: str | Path | None = None, reachable: bool = True) -> Scene:
    """Load a scene: ``None`` or ``"paper"`` -> the default, a preset name, or a TOML
    file whose keys override the defaults.

    Args:
        path_or_name: the scene.
        reachable: also require that the robot reaches the whole band its bows sweep
            (:func:`deltasort_jax.model.delta.check_band_reachable`; every command but
            ``workspace``, which shows where a robot does not reach).
    Raises:
        ValueError: naming the file, the parameter and its allowed range.
    """
    scene = _load_scene(path_or_name)
    if reachable:
        check_band_reachable(scene)
    return scene


def _load_scene(path_or_name: str | Path | None, chain: tuple[Path, ...] = ()) -> Scene:
    """:func:`load_scene` without the reachability check; ``chain``: the files whose
    ``preset`` led here (a preset may not name a file of its own chain)."""
    if path_or_name is None or str(path_or_name) == "paper":
        return Scene().validate()
    if not str(path_or_name).strip():
        raise ValueError(f"scene must be a TOML file or one of the presets {preset_names()}, got ''")
    p = Path(path_or_name)
    if p.is_dir():
        raise ValueError(f"scene file {p} is a folder; give a TOML file or one of the presets {preset_names()}")
    if not p.exists():
        preset = _PRESET_DIR / f"{path_or_name}.toml"
        if preset.exists():
            p = preset
        else:
            raise ValueError(
                f"scene must be a TOML file or one of the presets {preset_names()}, got {path_or_name!r}"
            )
    try:
        with open(p, "rb") as fh:
            data = tomllib.load(fh)
    except tomllib.TOMLDecodeError as exc:
        raise ValueError(f"scene file {p}: invalid TOML: {exc}") from exc
    except UnicodeDecodeError as exc:
        raise ValueError(f"scene file {p}: invalid TOML: not UTF-8 text ({exc.reason} at byte {exc.start})") from exc
    except OSError as exc:
        raise ValueError(f"scene file {p}: cannot be read ({exc.strerror})") from exc
    base = Scene()
    if "preset" in data:
        preset = data.pop("preset")
        if not isinstance(preset, str):
            raise ValueError(f"scene file {p}: preset must be a preset name or a TOML file, got {preset!r}")
        if p.resolve() in chain:
            raise ValueError(f"scene file {p}: preset {preset!r} leads back to {p} (a preset cycle)")
        base = _load_scene(preset, (*chain, p.resolve()))
    return from_mapping(data, base)


# ---------------------------------------------------------------------------------
# Traced parameters
# ---------------------------------------------------------------------------------
class Params(NamedTuple):
    """Traced numbers of one simulation. Scalars have shape (); batch them with vmap.

    Fields:
        belt_speed_mm_s: ()  conveyor speed; items move in -x.
        lam: ()              lambda of eq. 11 (mm * f-unit).
        a_max_mm_s2: ()      motion-law peak acceleration.
        v_max_mm_s: ()       motion-law cruise speed.
        h_mm: ()             bow height.
        corner_radius_mm: () bow corner blend radius R.
        pick_dwell_s: ()     dwell after each pick.
        place_dwell_s: ()    dwell after each place.
        x_min_mm: ()         downstream workspace limit (items lost past it).
        x_max_mm: ()         upstream workspace limit (items enter here).
        f_unit_mm: ()        mm per unit in which f of eq. 12 is evaluated.
        f_offset: ()         the +0.2 of eq. 12, in f units.
        start_xy_mm: (2,)    start point O.
        slots_mm: (N, 2)     slot coordinates in fill order.
    """

    belt_speed_mm_s: Any
    lam: Any
    a_max_mm_s2: Any
    v_max_mm_s: Any
    h_mm: Any
    corner_radius_mm: Any
    pick_dwell_s: Any
    place_dwell_s: Any
    x_min_mm: Any
    x_max_mm: Any
    f_unit_mm: Any
    f_offset: Any
    start_xy_mm: Any
    slots_mm: Any


def make_params(
    scene: Scene,
    order: str = "bottom_to_top",
    belt_speed_mm_s: float | None = None,
    lam: float | None = None,
    dtype: Any = np.float32,
    **overrides: Any,
) -> Params:
    """Build traced :class:`Params` from a scene (validated here, before any tracing).

    ``overrides`` may replace any field (e.g. ``a_max_mm_s2=...``); arrays are allowed
    for sweeps (then vmap over them).
    """
    check_order(order)
    speed = scene.belt_speed_mm_s if belt_speed_mm_s is None else belt_speed_mm_s
    check_belt_speed(speed, scene)
    lam = scene.lambda_ if lam is None else lam
    if np.any(np.asarray(lam) < 0) or not np.all(np.isfinite(np.asarray(lam, dtype=float))):
        raise ValueError(f"lambda must be a finite number >= 0, got {lam}")
    values = dict(
        belt_speed_mm_s=speed,
        lam=lam,
        a_max_mm_s2=scene.a_max_mm_s2,
        v_max_mm_s=scene.v_max_mm_s,
        h_mm=scene.h_mm,
        corner_radius_mm=scene.corner_radius_mm,
        pick_dwell_s=scene.pick_dwell_s,
        place_dwell_s=scene.place_dwell_s,
        x_min_mm=scene.x_min_mm,
        x_max_mm=scene.x_max_mm,
        f_unit_mm=scene.f_unit_mm,
        f_offset=scene.f_offset,
        start_xy_mm=scene.start_xy_mm,
        slots_mm=scene.slots(order),
    )
    for key, value in overrides.items():
        if key not in values:
            raise ValueError(f"unknown parameter {key!r}; allowed: {sorted(values)}")
        arr = np.asarray(value, dtype=np.float64)
        if key in ("a_max_mm_s2", "v_max_mm_s", "h_mm") and np.any(arr <= 0):
            raise ValueError(f"{key} must be > 0, got {value}")
        if key in ("pick_dwell_s", "place_dwell_s", "corner_radius_mm") and np.any(arr < 0):
            raise ValueError(f"{key} must be >= 0, got {value}")
        values[key] = value
    return Params(**{k: np.asarray(v, dtype=dtype) for k, v in values.items()})
