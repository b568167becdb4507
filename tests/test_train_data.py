"""Windows, augmentation and losses of the trainer, on small synthetic sessions.

`synthetic_session` builds a session whose feet swing periodically under a waist that walks with a
known speed and turn rate, so its labels are exact; other test files import it from here.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import llt_jax
from training.data.windows import (
    AugmentConfig,
    augment,
    features_of,
    frames_from_sessions,
    gather,
    window_starts,
)
from training.learn.losses import drift_loss, llt_loss

# Jitted once per signature: eager dispatch of the many small ops is far slower than compiling.
llt_loss = jax.jit(llt_loss, static_argnums=(4, 5, 6))
drift_loss = jax.jit(drift_loss, static_argnums=(4, 5))

TEMPLATE = np.array(
    [
        [[0.15, 0.0, 0.05], [0.05, 0.05, 0.03], [-0.05, 0.0, 0.05]],  # left: lateral marker on +y
        [[0.15, 0.0, 0.05], [0.05, -0.05, 0.03], [-0.05, 0.0, 0.05]],  # right: lateral marker on -y
    ],
    np.float32,
)


def _pose(R, t):
    T = np.zeros(R.shape[:-2] + (4, 4))
    T[..., :3, :3], T[..., :3, 3], T[..., 3, 3] = R, t, 1.0
    return T


def _rz(a):
    c, s = np.cos(a), np.sin(a)
    z, o = np.zeros_like(a), np.ones_like(a)
    return np.stack([np.stack([c, -s, z], -1), np.stack([s, c, z], -1), np.stack([z, z, o], -1)], -2)


def synthetic_session(seed: int = 0, frames: int = 300, fps: float = 30.0, hide: float = 0.05) -> dict:
    """A walking session with known labels: piecewise-constant speed and turn rate, feet swinging."""
    rng = np.random.default_rng(seed)
    t = np.arange(frames) / fps
    pieces = np.repeat(rng.integers(0, 4, size=frames // 60 + 1), 60)[
        :frames
    ]  # 0 stand, 1 straight, 2/3 turn
    speed = np.where(pieces == 0, 0.0, rng.uniform(0.8, 1.4)) * np.ones(frames)
    omega = np.select([pieces == 2, pieces == 3], [0.6, -0.6], 0.0)
    speed = np.convolve(np.pad(speed, 7, mode="edge"), np.ones(15) / 15, mode="valid")  # smooth changes
    omega = np.convolve(np.pad(omega, 7, mode="edge"), np.ones(15) / 15, mode="valid")
    yaw = np.concatenate([[0.0], np.cumsum(omega[:-1] / fps)])
    vel = speed[:, None] * np.stack([np.cos(yaw), np.sin(yaw)], -1)
    xy = np.concatenate([[[0.0, 0.0]], np.cumsum(vel[:-1] / fps, axis=0)])
    T_world_waist = _pose(_rz(yaw), np.concatenate([xy, np.full((frames, 1), 0.95)], -1))
    phase = 2 * np.pi * np.cumsum(np.where(speed > 0.05, 0.9, 0.0)) / fps
    feet = []
    for i, side in enumerate((1.0, -1.0)):
        ph = phase + i * np.pi
        p = np.stack(
            [0.25 * speed * np.sin(ph), side * 0.1 + 0.05 * omega, -0.87 + 0.04 * np.maximum(np.cos(ph), 0)],
            -1,
        )
        feet.append(_pose(_rz(0.3 * omega * np.sin(ph)), p))
    T_waist_foot = np.stack(feet, 1)  # (T, 2, 4, 4)
    pitch = np.deg2rad(60.0)  # optical axis pitched down from forward
    z_cam = np.array([np.cos(pitch), 0.0, -np.sin(pitch)])
    x_cam = np.array([0.0, -1.0, 0.0])
    R_waist_camera = np.stack([x_cam, np.cross(z_cam, x_cam), z_cam], -1)
    T_waist_camera = _pose(R_waist_camera, np.array([0.10, 0.0, 0.0]))
    T_camera_foot = np.linalg.inv(T_waist_camera) @ T_waist_foot
    markers = (
        np.einsum("tfij,fmj->tfmi", T_camera_foot[..., :3, :3], TEMPLATE) + T_camera_foot[:, :, None, :3, 3]
    )
    visible = rng.uniform(size=(frames, 2, 3)) >= hide
    labels, valid = llt_jax.labels_from_trajectory(T_world_waist, 1.0 / fps)
    return {
        "fps": np.float32(fps),
        "timestamps": t,
        "markers": markers.astype(np.float32),
        "marker_visible": visible,
        "template": TEMPLATE,
        "floor_normal_camera": np.broadcast_to(
            R_waist_camera.T @ np.array([0.0, 0.0, 1.0]), (frames, 3)
        ).astype(np.float32),
        "labels": np.asarray(labels, np.float32),
        "label_valid": np.asarray(valid),
        "segment": pieces.astype(np.int8),
        "T_world_waist": T_world_waist.astype(np.float32),
    }


def test_windows_stay_inside_sessions():
    sessions = [synthetic_session(0, 120), synthetic_session(1, 75)]
    frames = frames_from_sessions(sessions, ["a", "b"])
    starts = window_starts(frames, 50, 10)
    # 120 frames: starts 0..70 (8 windows); 75 frames: starts 120, 130, 140 (3 windows).
    np.testing.assert_array_equal(starts, np.r_[np.arange(0, 71, 10), 120, 130, 140])
    batch = gather(frames, starts[-1:], 50)
    np.testing.assert_array_equal(batch["labels"][0], sessions[1]["labels"][20:70])
    assert batch["markers"].shape == (1, 50, 2, 3, 3)
    np.testing.assert_allclose(batch["dt"], 1.0 / 30.0, rtol=1e-6)
    with pytest.raises(ValueError, match="stride"):
        window_starts(frames, 50, 0)


def test_features_of_synthetic_markers_are_rigid_fits():
    s = synthetic_session(0, 60, hide=0.0)
    feats, vis = jax.jit(features_of)(
        {k: jnp.asarray(s[k]) for k in ("markers", "marker_visible", "template", "floor_normal_camera")}
    )
    assert feats.shape == (60, 2, 9) and bool(jnp.all(vis))
    # Feet stay about 0.87 m below the waist: in the camera's floor frame z is near -0.87.
    np.testing.assert_allclose(np.asarray(feats[..., 2]), -0.87, atol=0.06)


def test_augment_hides_markers_and_adds_noise():
    s = synthetic_session(0, 50, hide=0.0)
    batch = {k: jnp.asarray(np.repeat(s[k][None], 64, 0)) for k in ("markers", "marker_visible")}
    cfg = AugmentConfig(marker_noise_m=0.01, marker_drop=0.1, foot_burst=1.0, max_burst=10)
    aug = jax.jit(augment, static_argnums=2)
    out = aug(jax.random.key(0), batch, cfg)
    hidden = 1.0 - float(jnp.mean(out["marker_visible"]))
    assert 0.1 < hidden < 0.35  # 10 % single drops plus a burst of 1..10 of 50 frames per foot
    noise = np.asarray(out["markers"] - batch["markers"])
    assert 0.008 < noise.std() < 0.012
    off = aug(jax.random.key(0), batch, AugmentConfig(0.0, 0.0, 0.0, 1))
    np.testing.assert_array_equal(np.asarray(off["marker_visible"]), np.asarray(batch["marker_visible"]))


def test_loss_is_masked_and_zero_at_the_labels():
    rng = np.random.default_rng(0)
    labels = jnp.asarray(rng.normal(size=(3, 50, 3)), jnp.float32)
    valid = jnp.asarray(rng.uniform(size=(3, 50)) > 0.2)
    dt = jnp.full((3, 50), 1 / 30, jnp.float32)
    scale = (1.0, 1.0, 0.05)
    terms = llt_loss(labels, labels, valid, dt, scale, 1.0, 1.0)
    assert float(terms.total) < 1e-12  # the two integrations may round differently
    # Errors on invalid frames do not count.
    pred = labels.at[..., 0].add(jnp.where(valid, 0.0, 5.0))
    assert float(llt_loss(pred, labels, valid, dt, scale, 1.0, 1.0).total) < 1e-12
    # A velocity error of 0.1 m/s on one axis everywhere: L_v = mean over (fwd, left) = 0.005.
    terms = llt_loss(labels.at[..., 0].add(0.1), labels, valid, dt, scale)
    np.testing.assert_allclose(float(terms.velocity), 0.005, rtol=1e-5)


def test_drift_loss_counts_integrated_error_and_has_exact_gradient():
    rng = np.random.default_rng(1)
    labels = jnp.asarray(rng.normal(scale=0.05, size=(2, 27, 3)) + np.array([1.0, 0.0, 0.0]), jnp.float64)
    valid = jnp.ones((2, 27), bool)
    dt = jnp.full((2, 27), 1 / 30)
    scale = (1.0, 1.0, 0.05)
    # A constant forward-speed bias b gives a position error of b * elapsed time; with our normalisation
    # (divide by the sub-window's duration) the 1-frame term is exactly b^2.
    b = 0.1
    straight = labels.at[..., 2].set(0.0)  # no turn, so the position errors of all steps add up in line
    d1 = drift_loss(straight.at[..., 0].add(b), straight, valid, dt, scale, subwindows=(1,))
    # subwindows (1,) plus the whole window (27): 1-frame term b^2; whole-window term mean_k (b k dt)^2 / (27 dt)^2.
    whole = np.mean((b * np.arange(1, 28) / 27) ** 2)
    np.testing.assert_allclose(float(d1), (b**2 + whole) / 2, rtol=1e-6)
    # Gradient through the integration matches central finite differences.
    pred = labels + jnp.asarray(rng.normal(scale=0.02, size=labels.shape))
    f = lambda p: drift_loss(p, labels, valid, dt, scale)
    g = jax.jit(jax.grad(f))(pred)
    direction = jnp.asarray(rng.normal(size=labels.shape))
    eps = 1e-6
    fd = (f(pred + eps * direction) - f(pred - eps * direction)) / (2 * eps)
    np.testing.assert_allclose(float(jnp.sum(g * direction)), float(fd), rtol=1e-5)


def test_split_keeps_every_copy_of_a_clip_on_one_side():
    from training.data.windows import clip_of, split_by_session

    assert clip_of("d/walk_003_mirrored_aug2.npz") == clip_of("d/walk_003.npz") == "d/walk_003"
    assert clip_of("d/walk_003_aug1.npz") == "d/walk_003" and clip_of("e/walk_003.npz") != "d/walk_003"
    names = [
        f"real/clip{c:02d}{m}{a}.npz" for c in range(20) for m in ("", "_mirrored") for a in ("", "_aug1")
    ] + [f"sim/session_{k:03d}.npz" for k in range(20)]
    train_idx, val_idx = split_by_session(names, 0.15, seed=3)
    assert sorted(train_idx + val_idx) == list(range(len(names))) and not set(train_idx) & set(val_idx)
    assert abs(len(val_idx) - 0.15 * len(names)) <= 4
    val_clips = {clip_of(names[i]) for i in val_idx}
    assert not val_clips & {clip_of(names[i]) for i in train_idx}
    assert any(c.startswith("real/") for c in val_clips)
    assert split_by_session(names, 0.15, seed=3) == (train_idx, val_idx)  # deterministic


def _camera_frame(x30, v30, position):
    """The test's camera: a frame at a 30 fps position, linear between the two data frames around it
    where both saw the foot, else the nearer one's (invisible: zeros)."""
    lo = int(np.floor(position + 1e-9))
    f = position - lo
    if f < 1e-6:
        return x30[lo], v30[lo]
    hi = lo + 1
    near = lo if f <= 0.5 else hi
    both = v30[lo] & v30[hi]
    x = np.where(both[:, None], x30[lo] + (x30[hi] - x30[lo]) * f, x30[near])
    return x, v30[near]


@pytest.mark.parametrize("fps", [15.0, 25.0])
def test_emulated_rate_windows_are_the_trackers_windows(fps):
    """A camera at 15 or 25 fps fed to the tracker's own window (`_push`, frame by frame) fills the same
    window that `emulate_rate` makes from the 30 fps data, in every phase of the frame pattern."""
    import types

    from llt_jax._tracker import _push
    from training.data.windows import RATE_LAG, emulate_rate, rate_patterns

    ((p, q),) = rate_patterns([fps], 30.0)
    n, frames = 50, 120
    rng = np.random.default_rng(3)
    x30 = rng.normal(size=(int(frames * p / q) + 4, 2, 9)).astype(np.float32)
    v30 = rng.uniform(size=x30.shape[:2]) > 0.3
    x30 = np.where(v30[..., None], x30, 0.0).astype(np.float32)
    tracker = types.SimpleNamespace(upsample=p, downsample=q, window=n, max_slots=-(-p // q))
    push = jax.jit(functools.partial(_push, tracker))
    window, window_visible = jnp.zeros((n, 2, 9)), jnp.zeros((n, 2), bool)
    last, last_visible = jnp.zeros((2, 9)), jnp.zeros(2, bool)
    checked = set()
    for i in range(frames):
        x, v = _camera_frame(x30, v30, i * p / q)
        window, window_visible = push(i, window, window_visible, last, last_visible, x, v)
        last, last_visible = jnp.asarray(x), jnp.asarray(v)
        top = (p * i) // q
        start = top - n + 1 + RATE_LAG  # the data window whose index n - 1 - RATE_LAG is slot `top`
        if start < 2:
            continue
        data = x30[start : start + n][None], v30[start : start + n][None]
        got, got_visible = emulate_rate(*data, p, q, jnp.asarray([i % q]))
        keep = slice(3, None)  # the oldest slots read frames from before the data window
        np.testing.assert_array_equal(np.asarray(got_visible[0, keep]), np.asarray(window_visible[keep]))
        np.testing.assert_allclose(np.asarray(got[0, keep]), np.asarray(window[keep]), atol=1e-5)
        checked.add(i % q)
    assert checked == set(range(q))


def test_emulate_rates_lags_the_labels_of_the_emulated_windows_only():
    from training.data.windows import RATE_LAG, emulate_rate, emulate_rates, rate_patterns

    b, n = 64, 50
    rng = np.random.default_rng(0)
    feats = jnp.asarray(rng.normal(size=(b, n, 2, 9)), jnp.float32)
    vis = jnp.ones((b, n, 2), bool)
    labels = jnp.asarray(rng.normal(size=(b, n, 3)), jnp.float32)
    valid, dt = jnp.ones((b, n), bool), jnp.full((b, n), 1 / 30, jnp.float32)
    patterns = rate_patterns([15.0, 25.0, 60.0], 30.0)
    assert patterns == ((2, 1), (6, 5))  # 60 fps: every other frame, nothing to emulate
    (f, _, imu, _), (lab, val, _), interval = emulate_rates(
        jax.random.key(1), (feats, vis, None, None), (labels, valid, dt), patterns, 0.5
    )
    assert imu is None
    changed = np.asarray(jnp.any(f != feats, axis=(1, 2, 3)))
    assert 0.3 < changed.mean() < 0.7  # about half the windows
    lagged = np.asarray(~val[:, 0])
    np.testing.assert_array_equal(lagged, changed)
    np.testing.assert_array_equal(np.asarray(lab[lagged, RATE_LAG:]), np.asarray(labels[lagged, :-RATE_LAG]))
    np.testing.assert_array_equal(np.asarray(lab[~lagged]), np.asarray(labels[~lagged]))
    np.testing.assert_allclose(np.unique(np.asarray(interval[changed])), [1.2, 2.0], rtol=1e-6)
    np.testing.assert_array_equal(np.asarray(interval[~changed]), 1.0)
    # camera targets (a model with rate_input): the mean label over a camera frame interval
    (f2, *_), (cam, cam_valid, _), interval2 = emulate_rates(
        jax.random.key(1), (feats, vis, None, None), (labels, valid, dt), patterns, 0.5, camera_targets=True
    )
    np.testing.assert_array_equal(np.asarray(f2), np.asarray(f))
    np.testing.assert_array_equal(np.asarray(interval2), np.asarray(interval))
    fifteen_rows = np.flatnonzero(np.asarray(interval) == 2.0)
    for row in fifteen_rows[:3]:
        want = labels[row]
        # output slot k is data position k - 1: a frame's slot (odd k) and the one it interpolates
        # before it (even k) move by the labels from that frame over two data frames
        for k in range(3, n - 1, 2):
            np.testing.assert_allclose(cam[row, k], 0.5 * (want[k - 1] + want[k]), atol=1e-6)
            np.testing.assert_allclose(cam[row, k - 1], 0.5 * (want[k - 1] + want[k]), atol=1e-6)
    twentyfive = np.asarray(interval) == np.float32(1.2)
    assert not np.asarray(cam_valid[twentyfive, 0]).any() and np.asarray(cam_valid[twentyfive, 2:]).all()
    np.testing.assert_array_equal(np.asarray(cam[~changed]), np.asarray(labels[~changed]))
    # at 15 fps every other slot of a fully visible window is the mean of its neighbours
    fifteen, _ = emulate_rate(feats, vis, 2, 1, jnp.zeros(b, jnp.int32))
    mid = 0.5 * (fifteen[:, 1:-2:2] + fifteen[:, 3::2])
    np.testing.assert_allclose(np.asarray(fifteen[:, 2:-1:2]), np.asarray(mid), atol=1e-5)


def test_fine_tuning_weights_add_a_new_input_at_zero():
    """`merge_init`: the given model's weights, and zeros for a new input's embedding, so that the new
    model (with `rate_input`) starts with the given model's output at every frame interval."""
    from training.learn.train import merge_init

    small = dict(d_foot=16, heads=2, mlp_hidden=16)
    apply_old, old = llt_jax.init_model(llt_jax.LLTConfig(**small), jax.random.key(0))
    apply_new, fresh = llt_jax.init_model(llt_jax.LLTConfig(**small, rate_input=True), jax.random.key(1))
    params, added = merge_init(fresh, old)
    assert added == ["['rate_embed']['bias']", "['rate_embed']['kernel']"]
    rng = np.random.default_rng(0)
    x = jnp.asarray(rng.normal(size=(3, 50, 2, 9)), jnp.float32)
    v = jnp.asarray(rng.uniform(size=(3, 50, 2)) < 0.8)
    want = apply_old(old, x, v)
    got = apply_new(params, x, v, llt_jax.ModelInputs(frame_interval=jnp.asarray([1.0, 1.2, 2.0])))
    np.testing.assert_allclose(np.asarray(got), np.asarray(want), atol=1e-6)
    with pytest.raises(ValueError, match="another model size"):
        merge_init(llt_jax.init_model(llt_jax.LLTConfig(d_foot=32, heads=2), jax.random.key(0))[1], old)
    with pytest.raises(ValueError, match="parameters this model has not"):
        merge_init(old, fresh)
