"""The camera and the location filter (deltasort_jax.engine.vision) against the plain
reference (deltasort_jax.baselines.vision_reference), their invariants, perfect
sensing, determinism, vmap and the absence of recompiles."""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from deltasort_jax.baselines.vision_reference import camera_reference, filter_reference, metrics_reference
from deltasort_jax.engine import vision as V
from deltasort_jax.model.scene import Scene

SCENE = Scene()
N = 96  # items per test stream
Q = V.frames_per_item(SCENE)
# the sizes most tests share (one compile): room for a track per detection and a wide
# window, so that even the noisiest cases match the all-tracks reference exactly
SIZES = V.vision_sizes(SCENE, N, track_window=256, track_capacity=N * Q)
TRACES = {"n": 0}


@functools.partial(jax.jit, static_argnames=("sizes", "unroll"))
def _run(key, x0, y0, valid, v, vp, sizes, unroll=1):
    """One stream end to end (scan unroll 1 here: the same results, a faster compile)."""
    TRACES["n"] += 1
    det = V.camera_frames(key, x0, y0, valid, v, vp, sizes)
    tracks = V.location_filter(det, vp, sizes, unroll=unroll)
    return det, tracks, V.filter_metrics(x0, y0, valid, det, tracks), V.item_tracks(x0, valid, det, tracks)


def _vp(scene=SCENE, **changes):
    return V.vision_params(scene.replace(**changes) if changes else scene, np.float64)


def _stream(seed, n=N, length_mm=600.0, x_start=500.0):
    """n items uniform over length_mm of belt upstream of x_start (overlaps allowed:
    dense enough that merges and duplicates happen with a loose tolerance)."""
    rng = np.random.default_rng(seed)
    x0 = x_start + rng.uniform(0.0, length_mm, n)
    y0 = rng.uniform(SCENE.belt_y_min_mm, SCENE.belt_y_max_mm, n)
    valid = np.ones(n, bool)
    valid[-5:] = False  # padding
    return x0, y0, valid


def _np(tree):
    return jax.tree.map(np.asarray, tree)


def _compare_to_reference(key, x0, y0, valid, v, vp, sizes):
    det, tracks, metrics, _ = _np(_run(key, x0, y0, valid, v, vp, sizes))
    assert int(tracks.window_misses) == 0 and int(tracks.overflow_tracks) == 0
    # the camera, from the same draws
    draws = V.camera_draws(key, len(x0), sizes.frames_per_item, jnp.float64)
    cam = camera_reference(draws, x0, y0, valid, v, vp, sizes.frames_per_item)
    for name in ("item", "frame", "in_view", "detected"):
        np.testing.assert_array_equal(getattr(det, name), cam[name], err_msg=name)
    for name in ("t_s", "encoder_mm", "bx_mm", "by_mm"):
        np.testing.assert_allclose(getattr(det, name), cam[name], rtol=0, atol=1e-9, err_msg=name)
    # the filter, fed the same detections
    ref = filter_reference(det, vp)
    np.testing.assert_array_equal(tracks.det_track, ref["det_track"])
    k = ref["n_tracks"]
    assert int(tracks.n_tracks) == k
    assert tracks.valid[:k].all() and not tracks.valid[k:].any()
    for name in ("x0_mm", "y0_mm", "t_last_s", "t_handoff_s"):
        np.testing.assert_allclose(getattr(tracks, name)[:k], ref[name], rtol=0, atol=1e-8, err_msg=name)
        assert np.isnan(getattr(tracks, name)[k:]).all()
    for name in ("count", "item_of", "mixed", "grip_ok"):
        np.testing.assert_array_equal(getattr(tracks, name)[:k], ref[name], err_msg=name)
    expect = metrics_reference(x0, y0, valid, det, ref)
    assert set(metrics) == set(V.METRIC_NAMES) == set(expect)
    for name, value in expect.items():
        np.testing.assert_allclose(float(metrics[name]), value, rtol=1e-9, atol=1e-9, err_msg=name)
    return det, tracks, metrics


# ---------------------------------------------------------------------------------
# against the reference
# ---------------------------------------------------------------------------------
@pytest.mark.parametrize("seed, changes", [
    (0, {}),  # the paper scene's camera: few merges
    (1, {"detect_sigma_mm": 3.0, "filter_tol_mm": 15.0, "detect_prob": 0.7}),  # merges and duplicates
    # many duplicates; a trigger in whole pulses of a coarse encoder (37.5 mm)
    (2, {"detect_sigma_mm": 6.0, "filter_tol_mm": 4.0, "camera_trigger_mm": 37.3, "encoder_resolution_mm": 0.5}),
])
def test_camera_and_filter__equal_the_reference(seed, changes):
    vp = _vp(**changes)
    q = V.frames_per_item(SCENE.replace(**changes))
    sizes = SIZES if q == Q else V.vision_sizes(SCENE.replace(**changes), N, track_window=256,
                                                  track_capacity=N * q)
    x0, y0, valid = _stream(seed)
    det, tracks, metrics = _compare_to_reference(jax.random.key(seed), x0, y0, valid, 90.0 + seed, vp, sizes)
    if seed > 0:  # the noisy cases do exercise the hard paths
        assert tracks.mixed.any() or metrics["duplicate_tracks"] > 0


@given(seed=st.integers(0, 2**16), sigma=st.floats(0.0, 8.0), tol=st.floats(0.5, 25.0),
       prob=st.floats(0.3, 1.0), v=st.floats(1.0, 500.0))
def test_filter__equals_the_reference_on_random_frames(seed, sigma, tol, prob, v):
    sizes = SIZES
    vp = _vp(detect_sigma_mm=sigma, filter_tol_mm=tol, detect_prob=prob)
    x0, y0, valid = _stream(seed, length_mm=400.0)
    _compare_to_reference(jax.random.key(seed), x0, y0, valid, v, vp, sizes)


def _spaced_stream(seed, n=N, pitch=24.0, jitter=1.5):
    """n items on random points of a pitch x pitch grid over the item band, jittered:
    centres at least pitch - 2 jitter apart (a non-overlapping stream)."""
    rng = np.random.default_rng(seed)
    rows = int((SCENE.belt_y_max_mm - SCENE.belt_y_min_mm) // pitch)
    cells = rng.choice(rows * (2 * n // rows + 2), n, replace=False)
    x0 = 500.0 + (cells // rows) * pitch + rng.uniform(-jitter, jitter, n)
    y0 = SCENE.belt_y_min_mm + pitch / 2 + (cells % rows) * pitch + rng.uniform(-jitter, jitter, n)
    valid = np.ones(n, bool)
    valid[-5:] = False
    return x0, y0, valid


@jax.jit
def _cluster_certified(key, x0, y0, valid, v, vp):
    det = V.camera_frames(key, x0, y0, valid, v, vp, SIZES)
    return ~V._cluster_assign(det, vp, SIZES)[3]


@pytest.mark.parametrize("sigma, tol, prob, certified", [
    (0.0, 8.0, 1.0, True), (0.5, 8.0, 0.9, True), (1.0, 8.0, 0.6, True),
    (3.0, 8.0, 0.99, False),  # an item's detections spread wider than the tolerance
    (0.5, 22.0, 1.0, False),  # a tolerance beyond the items' least distance (21 mm)
])
def test_filter__the_cluster_path_is_certified_on_spaced_items_and_equals_the_reference(sigma, tol, prob, certified):
    # the default path on a non-overlapping stream: each item one track, proven, and the
    # same tracks as the all-tracks reference; where the proof fails the stream goes to
    # the scan, with the same result
    vp = _vp(detect_sigma_mm=sigma, filter_tol_mm=tol, detect_prob=prob)
    x0, y0, valid = _spaced_stream(int(sigma * 10 + tol))
    key = jax.random.key(int(tol))
    det, tracks, metrics = _compare_to_reference(key, x0, y0, valid, 60.0, vp, SIZES)
    assert bool(_cluster_certified(key, x0, y0, valid, 60.0, vp)) == certified
    if certified:
        assert int(tracks.n_tracks) == int((det.detected.reshape(N, -1).any(axis=1)).sum())
        assert metrics["duplicate_tracks"] == metrics["merged_items"] == 0


@pytest.mark.parametrize("window", [16, 256])
def test_filter__the_cluster_path_equals_the_scan_bit_for_bit_and_certifies_its_window(window):
    # a small window: tracks evicted while their item is still in view make the scan's
    # evictions doubtful, and the cluster path must then fall back to the scan
    sizes = V.vision_sizes(SCENE, N, track_window=window, track_capacity=N * Q)
    b = 6
    rng = np.random.default_rng(window)
    sigmas = [0.0, 0.5, 3.0, 1.0, 0.5, 3.0]  # 3 mm: an item's box wider than the tolerance (the scan)
    vps = [_vp(detect_sigma_mm=s, filter_tol_mm=float(t)) for s, t in
           zip(sigmas, rng.choice([8.0, 12.0], b), strict=True)]
    vp = jax.tree.map(lambda *a: np.stack(a), *vps)
    x0, y0, valid = (np.stack(a) for a in zip(*[_spaced_stream(int(s)) for s in rng.integers(0, 1 << 16, b)],
                                                 strict=True))

    @jax.jit
    def paths(keys, x0, y0, valid, v, vp):
        def one(key, x0, y0, valid, v, vp):
            det = V.camera_frames(key, x0, y0, valid, v, vp, sizes)
            return (V.location_filter(det, vp, sizes, method="cluster"),
                    V.location_filter(det, vp, sizes, method="scan"), V._cluster_assign(det, vp, sizes)[3])
        return jax.vmap(one)(keys, x0, y0, valid, v, vp)

    keys, v = jax.random.split(jax.random.key(window), b), rng.uniform(5.0, 300.0, b)
    clus, ref, fallback = _np(paths(keys, x0, y0, valid, v, vp))
    for name in V.Tracks._fields:
        np.testing.assert_array_equal(getattr(clus, name), getattr(ref, name), err_msg=name)
    assert not (~fallback & (ref.window_misses > 0)).any()
    assert fallback.all() if window == 16 else (fallback == (np.array(sigmas) == 3.0)).all()  # a mixed batch
    # nested vmap (the fallback's batching rule at two levels): the same tracks (another
    # program: the scan's means may round differently in the last bit)
    nested = jax.jit(jax.vmap(jax.vmap(lambda k, x0, y0, valid, v, vp: V.location_filter(
        V.camera_frames(k, x0, y0, valid, v, vp, sizes), vp, sizes))))
    two = lambda a: a.reshape((2, 3) + a.shape[1:])  # noqa: E731
    out = _np(nested(*jax.tree.map(two, (keys, x0, y0, valid, v, vp))))
    for name in V.Tracks._fields:
        got, want = getattr(out, name).reshape(getattr(ref, name).shape), getattr(ref, name)
        if np.issubdtype(want.dtype, np.floating):
            np.testing.assert_allclose(got, want, rtol=1e-12, atol=0, err_msg=name)
        else:
            np.testing.assert_array_equal(got, want, err_msg=name)
    if window == 16:
        assert (ref.window_misses > 0).any()


# ---------------------------------------------------------------------------------
# invariants and perfect sensing
# ---------------------------------------------------------------------------------
def test_filter__every_detection_in_exactly_one_track():
    sizes = SIZES
    x0, y0, valid = _stream(3)
    det, tracks, metrics, (named, dets) = _np(_run(jax.random.key(3), x0, y0, valid, 50.0,
                                                   _vp(detect_sigma_mm=4.0, filter_tol_mm=10.0), sizes))
    assert ((tracks.det_track >= 0) == det.detected).all()
    k = int(tracks.n_tracks)
    assert 0 < k <= det.detected.sum()
    np.testing.assert_array_equal(np.bincount(tracks.det_track[det.detected], minlength=k), tracks.count[:k])
    assert tracks.count[:k].sum() == det.detected.sum() == metrics["detections"]
    assert named.sum() == k and dets.sum() == det.detected.sum()
    assert not det.in_view.reshape(N, -1)[~valid].any()  # padding is never seen
    assert np.isnan(det.bx_mm[~det.detected]).all()
    # a track's item has a detection in it; mixed iff two items' detections
    for t in range(k):
        items = set(det.item[tracks.det_track == t].tolist())
        assert tracks.item_of[t] in items and tracks.mixed[t] == (len(items) > 1)


def test_filter__perfect_sensing_gives_one_exact_track_per_item():
    # items on a grid 25 mm apart (> filter_tol), spacing <= view length
    xs, ys = np.meshgrid(np.arange(12) * 25.0, np.linspace(-360.0, -90.0, 8))
    x0, y0 = 480.0 + xs.ravel() + 0.3, ys.ravel()
    valid = np.ones(len(x0), bool)
    scene = SCENE.replace(detect_prob=1.0, detect_sigma_mm=0.0, filter_tol_mm=10.0)
    assert len(x0) == N
    sizes = SIZES
    vp = V.vision_params(scene, np.float64)
    det, tracks, metrics, (named, dets) = _np(_run(jax.random.key(7), x0, y0, valid, 80.0, vp, sizes))
    n = len(x0)
    assert int(tracks.n_tracks) == n == metrics["items"] == metrics["tracks"]
    assert sorted(tracks.item_of[:n].tolist()) == list(range(n))
    np.testing.assert_allclose(tracks.x0_mm[:n], x0[tracks.item_of[:n]], atol=1e-9)
    np.testing.assert_allclose(tracks.y0_mm[:n], y0[tracks.item_of[:n]], atol=1e-9)
    assert tracks.grip_ok[:n].all() and not tracks.mixed.any()
    assert metrics["position_error_mm_mean"] == metrics["position_error_mm_p99"] == 0.0
    for name in ("duplicate_tracks", "merged_items", "undetected_items", "overflow_tracks"):
        assert metrics[name] == 0, name
    assert (named == 1).all() and (dets >= sizes.frames_per_item - 1).all()
    # handed over once the item left the view (estimated = true position), plus latency
    half = scene.item_diameter_mm / 2
    leave = (x0[tracks.item_of[:n]] - (scene.camera_fov_x_min_mm + half)) / 80.0
    np.testing.assert_allclose(tracks.t_handoff_s[:n], np.maximum(leave, tracks.t_last_s[:n])
                               + scene.frame_latency_s, atol=1e-9)
    assert (tracks.t_last_s[:n] <= leave + 1e-9).all()


def test_camera__a_trigger_beyond_the_view_lets_items_pass_unseen():
    scene = SCENE.replace(camera_trigger_mm=400.0, detect_prob=1.0)
    sizes = V.vision_sizes(scene, N)
    assert sizes.frames_per_item == 1
    x0, y0, valid = _stream(4)
    det, tracks, metrics, _ = _np(_run(jax.random.key(4), x0, y0, valid, 60.0,
                                       V.vision_params(scene, np.float64), sizes))
    seen = det.in_view.reshape(N, 1).any(axis=1)
    assert 0 < metrics["undetected_items"] == (valid & ~seen).sum()
    # an item is in view iff wholly inside the field of view at its frame's encoder value
    x_at = x0[det.item] - det.encoder_mm
    half = scene.item_diameter_mm / 2
    inside = (x_at >= scene.camera_fov_x_min_mm + half) & (x_at <= scene.camera_fov_x_max_mm - half)
    np.testing.assert_array_equal(det.in_view, inside & valid[det.item])


# ---------------------------------------------------------------------------------
# sizes, encoder, window, capacity, bad input
# ---------------------------------------------------------------------------------
def test_sizes__frames_per_item_and_encoder_spacing():
    assert V.effective_trigger_mm(40.0, 0.0) == 40.0
    assert V.effective_trigger_mm(40.02, 0.05) == pytest.approx(40.0)
    assert V.effective_trigger_mm(0.01, 0.05) == pytest.approx(0.05)  # at least one pulse
    sizes = V.vision_sizes(SCENE, 3000)
    view = SCENE.camera_fov_x_max_mm - SCENE.camera_fov_x_min_mm - SCENE.item_diameter_mm
    assert sizes.frames_per_item == int(view // 40.0) + 1 == 5
    assert sizes.track_capacity == 3000 + max(SCENE.items_per_beat, 300)
    assert 64 <= sizes.track_window <= 160 and sizes.track_window % 16 == 0
    # frames are exactly on encoder ticks: e_f = f * spacing
    scene = SCENE.replace(camera_trigger_mm=33.33, encoder_resolution_mm=0.5)
    vp = V.vision_params(scene, np.float64)
    assert float(vp.trigger_mm) == pytest.approx(33.5)
    for bad, match in [(dict(n_items=0), "n_items"), (dict(n_items=10, track_window=0), "track_window"),
                       (dict(n_items=10, track_capacity=0), "track_capacity")]:
        with pytest.raises(ValueError, match=match):
            V.vision_sizes(SCENE, **bad)
    x0, y0, valid = _stream(0)
    for v in (0.0, -1.0, np.nan):
        with pytest.raises(ValueError, match="belt_speed_mm_s"):
            V.camera_frames(jax.random.key(0), x0, y0, valid, v, _vp(), V.vision_sizes(SCENE, N))


def test_filter__a_small_window_is_flagged_and_capacity_overflow_counted():
    x0, y0, valid = _stream(5)
    small = V.vision_sizes(SCENE, N, track_window=4)
    _, tracks, _, _ = _np(_run(jax.random.key(5), x0, y0, valid, 70.0, _vp(), small))
    assert tracks.window_misses > 0
    capped = V.vision_sizes(SCENE, N, track_window=256, track_capacity=20)
    det, tracks, metrics, _ = _np(_run(jax.random.key(5), x0, y0, valid, 70.0, _vp(), capped))
    full = filter_reference(det, _vp())
    assert tracks.n_tracks == 20 and metrics["overflow_tracks"] == full["n_tracks"] - 20
    keep = full["det_track"] < 20
    np.testing.assert_array_equal(tracks.det_track, np.where(keep, full["det_track"], -1))


# ---------------------------------------------------------------------------------
# determinism, vmap, recompiles
# ---------------------------------------------------------------------------------
def test_front_end__deterministic_by_key_vmappable_and_compiled_once():
    sizes = SIZES
    x0, y0, valid = _stream(6)
    vp = _vp(detect_sigma_mm=2.0)
    a = _np(_run(jax.random.key(1), x0, y0, valid, 40.0, vp, sizes))
    traces = TRACES["n"]
    b = _np(_run(jax.random.key(1), x0, y0, valid, 40.0, vp, sizes))
    jax.tree.map(np.testing.assert_array_equal, a, b)
    c = _np(_run(jax.random.key(2), x0, y0, valid, 40.0, vp, sizes))
    assert not np.array_equal(a[0].bx_mm, c[0].bx_mm, equal_nan=True)
    # speed, noise, probability, tolerances and latency are traced: no new trace
    for v, changes in [(300.0, {}), (40.0, {"detect_sigma_mm": 0.0, "detect_prob": 0.5}),
                       (10.0, {"filter_tol_mm": 3.0, "grip_tol_mm": 1.0, "frame_latency_s": 0.2})]:
        _run(jax.random.key(3), x0, y0, valid, v, _vp(**changes), sizes)
    assert TRACES["n"] == traces
    # vmap over streams (keys, items, speeds) equals one stream at a time
    keys = jax.random.split(jax.random.key(9), 3)
    streams = [_stream(s) for s in (10, 11, 12)]
    speeds = np.array([20.0, 90.0, 400.0])
    xs, ys, vs = (np.stack([s[i] for s in streams]) for i in range(3))
    batched = _np(jax.vmap(lambda k, a, b, c, v: _run(k, a, b, c, v, vp, sizes))(keys, xs, ys, vs, speeds))
    for i in range(3):
        one = _np(_run(keys[i], xs[i], ys[i], vs[i], speeds[i], vp, sizes))
        jax.tree.map(lambda p, q, i=i: np.testing.assert_allclose(p[i], q, rtol=1e-12), batched, one)


def test_frames_dense__frames_by_items():
    sizes = SIZES
    x0, y0, valid = _stream(8)
    det, tracks, _, _ = _np(_run(jax.random.key(8), x0, y0, valid, 25.0, _vp(), sizes))
    dense = V.frames_dense(det, N)
    f = dense["frame"]
    assert (np.diff(f) == 1).all() and dense["in_view"].shape == (len(f), N)
    assert dense["in_view"].sum() == det.in_view.sum() and dense["detected"].sum() == det.detected.sum()
    np.testing.assert_allclose(dense["encoder_mm"], f * float(_vp().trigger_mm), atol=1e-9)
    np.testing.assert_allclose(dense["t_s"], dense["encoder_mm"] / 25.0, atol=1e-12)
    rows, cols = np.nonzero(dense["detected"])
    np.testing.assert_allclose(dense["x_meas_mm"][rows, cols] + dense["encoder_mm"][rows],
                               dense["bx_mm"][rows, cols], atol=1e-9)
    # each frame's items are those whose position then is wholly in view
    assert (dense["in_view"].sum(axis=1) > 0).any()


def _order_oracle(frame, detected, bx):
    det_idx = sorted(np.flatnonzero(detected), key=lambda j: (int(frame[j]), float(bx[j]), int(j)))
    return np.array(det_idx + [j for j in range(len(frame)) if not detected[j]])


@pytest.mark.parametrize("case", ["noisy", "ties_and_long_runs"])
def test_controller_order__is_frame_then_x_then_index(case):
    rng = np.random.default_rng(13)
    m = 301  # odd: the transposition passes' padding
    frame = rng.integers(-3, 9, m)
    detected = rng.random(m) < 0.8
    enc = frame * 40.0
    if case == "noisy":
        bx = enc + rng.uniform(440.0, 660.0, m)
    else:  # equal x (ties -> index) and 60 detections within 1e-6 mm in one frame
        bx = enc + rng.choice([470.0, 500.0, 500.0 + 1e-9], m)
        frame[:60], bx[:60] = 2, 80.0 + 500.0 + rng.uniform(0, 1e-6, 60)
        enc[:60] = 80.0
    det = V.Detections(item=np.arange(m) // 5, frame=frame.astype(np.int32), t_s=enc / 50.0, encoder_mm=enc,
                       in_view=detected, detected=detected, bx_mm=np.where(detected, bx, np.nan),
                       by_mm=np.zeros(m), true_x0_mm=np.zeros(m // 5), true_y0_mm=np.zeros(m // 5),
                       belt_speed_mm_s=50.0)
    order, x = jax.jit(V.controller_order)(det, _vp(detect_sigma_mm=0.0))
    np.testing.assert_array_equal(np.asarray(order), _order_oracle(frame, detected, bx))
    np.testing.assert_array_equal(np.asarray(x), np.where(detected, bx, np.inf)[np.asarray(order)])


# ---------------------------------------------------------------------------------
# the frame-synchronous path equals the per-detection scan bit for bit
# ---------------------------------------------------------------------------------
@functools.partial(jax.jit, static_argnames=("sizes",))
def _both_paths(keys, x0, y0, valid, v, vp, sizes):
    def one(key, x0, y0, valid, v, vp):
        det = V.camera_frames(key, x0, y0, valid, v, vp, sizes)
        fallback = V._frame_assign(det, vp, sizes, V.filter_bands(sizes))[3]
        return (V.location_filter(det, vp, sizes, method="frames"), V.location_filter(det, vp, sizes, method="scan"),
                fallback, V.location_filter(det, vp, sizes, method="cluster"), V._cluster_assign(det, vp, sizes)[3])
    return jax.vmap(one)(keys, x0, y0, valid, v, vp)


@pytest.mark.parametrize("window, trigger", [(64, 10.0)])
def test_filter__frames_path_equals_the_scan_bit_for_bit(window, trigger):
    # 8 streams per case, noise, tolerance (up to well beyond the item spacing) and
    # detection probability drawn per stream; the smaller window (and 18 frames per
    # item) also exercises the eviction checks and the fallback to the scan
    rng = np.random.default_rng(window)
    scene = SCENE.replace(camera_trigger_mm=trigger)
    sizes = V.vision_sizes(scene, N, track_window=window, track_capacity=N * V.frames_per_item(scene))
    b = 8
    vps = [V.vision_params(scene.replace(detect_sigma_mm=float(s), filter_tol_mm=float(t), detect_prob=float(p)),
                           np.float64)
           for s, t, p in zip(rng.choice([0.0, 0.5, 3.0, 8.0, 20.0], b), rng.choice([0.0, 0.5, 4.0, 8.0, 25.0, 40.0], b),
                              rng.uniform(0.3, 1.0, b), strict=True)]
    vp = jax.tree.map(lambda *a: np.stack(a), *vps)
    streams = [_stream(int(s), length_mm=float(rng.choice([150.0, 400.0, 600.0]))) for s in rng.integers(0, 1 << 16, b)]
    x0, y0, valid = (np.stack([s[i] for s in streams]) for i in range(3))
    fast, ref, fallback, clus, clus_fallback = _np(_both_paths(jax.random.split(jax.random.key(window), b), x0, y0,
                                                               valid, rng.uniform(1.0, 500.0, b), vp, sizes))
    for name in V.Tracks._fields:
        np.testing.assert_array_equal(getattr(fast, name), getattr(ref, name), err_msg=name)
        np.testing.assert_array_equal(getattr(clus, name), getattr(ref, name), err_msg=name)
    assert not (~clus_fallback & (ref.window_misses > 0)).any()  # certified only where the scan is exact
    assert (ref.window_misses > 0).any() if window == 64 else not ref.window_misses.any()
    assert (~fallback).sum() >= 4 and (fallback.any() if window == 64 else True)  # both paths taken
    with pytest.raises(ValueError, match="method"):
        V.location_filter(V.camera_frames(jax.random.key(0), x0[0], y0[0], valid[0], 50.0, vps[0], sizes), vps[0],
                          sizes, method="bogus")


@pytest.mark.parametrize("n", [1, 2, 301, 1000])
def test_sorted_order__is_the_stable_argsort_with_the_invalid_last(n):
    rng = np.random.default_rng(n)
    cases = [rng.uniform(-1e4, 1e4, n),  # spread
             rng.choice([3.0, 3.0 + 1e-9, 7.5], n),  # ties and keys within a quantum
             np.full(n, 2.0)]
    fn = jax.jit(V.sorted_order)
    for key in cases:
        for valid in (rng.random(n) < 0.8, np.ones(n, bool), np.zeros(n, bool)):
            expect = np.argsort(np.where(valid, key, np.inf), kind="stable")
            np.testing.assert_array_equal(np.asarray(fn(key, valid)), expect)
            np.testing.assert_array_equal(np.asarray(fn(key.astype(np.float32), valid)),
                                          np.argsort(np.where(valid, key.astype(np.float32), np.inf), kind="stable"))


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_fastrandom__equals_jax_random_bit_for_bit(dtype):
    # the camera's draws come from engine/fastrandom.py: the same values as jax.random
    from deltasort_jax.engine import fastrandom

    @jax.jit
    def both(key):
        k = jax.random.split(key, 3)
        mine = fastrandom.draws(tuple(k), ("uniform", "normal", "normal"), (37, 5), dtype)
        ref = (jax.random.uniform(k[0], (37, 5), dtype), jax.random.normal(k[1], (37, 5), dtype),
               jax.random.normal(k[2], (37, 5), dtype))
        return mine, ref, fastrandom.random_bits(k[0], (11,), 32), jax.random.bits(k[0], (11,), np.uint32)

    for key in (jax.random.PRNGKey(3), jax.random.key(2**31 + 7)):
        mine, ref, b_mine, b_ref = _np(both(key))
        for a, b in zip(mine, ref, strict=True):
            assert a.dtype == b.dtype == dtype
            np.testing.assert_array_equal(a, b)
        np.testing.assert_array_equal(b_mine, b_ref)
    keys = jax.random.split(jax.random.PRNGKey(9), 4)  # vmapped, as the camera is
    np.testing.assert_array_equal(*_np((jax.vmap(lambda k: V.camera_draws(k, 20, 3, dtype))(keys),
                                        jax.vmap(lambda k: tuple(f(kk, (20, 3), dtype) for f, kk in zip(
                                            (jax.random.uniform, jax.random.normal, jax.random.normal),
                                            jax.random.split(k, 3), strict=True)))(keys))))
    with pytest.raises(ValueError, match="dtype"):
        fastrandom.draws((jax.random.PRNGKey(0),), ("uniform",), (2,), np.float16)
