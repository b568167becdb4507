"""The simulated D435i IMU (training.sim.imu), sessions with IMU (format 2), and the tracker's IMU fusion
(llt_jax._imu): the gyro integrates back to the trajectory, fusion is causal and equal in the step and the
batch, frames without IMU fall back to vision, and fusion beats vision alone on the turn."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

import llt_jax as L
from llt_jax import _imu
from training.data import session as ses
from training.data.simulated import simulate_session
from training.sim.imu import GRAVITY, ImuConfig, simulate_imu


@pytest.fixture(scope="module")
def walk():
    """Half a minute of simulated walking after a 2 s standing start, with the default IMU."""
    return simulate_session(5, 0.5, standing_start=2.0)


def _integrate_gyro(t0, R0, imu_time, gyro):
    """Rotations at the samples from R0 at t0, integrating the body rates (midpoint rule)."""
    R = Rotation.from_matrix(R0)
    out = []
    prev_t, prev_w = t0, gyro[0].astype(np.float64)
    for t, w in zip(imu_time, gyro.astype(np.float64), strict=True):
        R = R * Rotation.from_rotvec(0.5 * (prev_w + w) * (t - prev_t))
        out.append(R)
        prev_t, prev_w = t, w
    return out


def _check_integrates_back(T_world_camera, times, per_minute_deg, gyro_hz=200.0):
    imu = simulate_imu(T_world_camera, times, np.random.default_rng(0), ImuConfig.ideal(gyro_hz=gyro_hz))
    T_world_imu = T_world_camera @ imu["T_camera_imu"].astype(np.float64)
    rotations = _integrate_gyro(times[0], T_world_imu[0, :3, :3], imu["imu_time"], imu["gyro"])
    # compare at every frame time: the last sample at or before it, carried to the frame with its rate
    last = np.searchsorted(imu["imu_time"], times[1:], side="right") - 1
    worst = 0.0
    for i, k in enumerate(last, start=1):
        R = rotations[k] * Rotation.from_rotvec(imu["gyro"][k] * (times[i] - imu["imu_time"][k]))
        err = (Rotation.from_matrix(T_world_imu[i, :3, :3]).inv() * R).magnitude()
        worst = max(worst, np.degrees(err))
    minutes = (times[-1] - times[0]) / 60.0
    assert worst / minutes < per_minute_deg, f"gyro integrates to {worst:.4f} deg after {minutes:.2f} min"
    return worst


def test_gyro_integrates_back_to_the_simulated_trajectory(walk):
    T = walk["T_world_waist"].astype(np.float64) @ walk["T_waist_camera"].astype(np.float64)
    _check_integrates_back(T, walk["timestamps"], per_minute_deg=0.1)


@pytest.mark.shared
def test_gyro_integrates_back_to_a_mocap_clip(shared_data):
    from training.data.bvh.batch import session_from_bvh

    clip = sorted((shared_data / "bandai-walk").glob("*turn-left*.bvh"))[0]
    s, _ = session_from_bvh(clip)
    T = s["T_world_waist"].astype(np.float64) @ s["T_waist_camera"].astype(np.float64)
    # The simulated rate is the rotation's own derivative: sampled finely enough, it integrates back to
    # 0.1 deg/min. At the D435i's 200 Hz a jerky mocap clip loses a few hundredths of a degree in seconds
    # to the integration itself (the error falls as 1 / rate^2: 0.028 deg at 200 Hz, 0.0007 at 1 kHz).
    _check_integrates_back(T, s["timestamps"], per_minute_deg=0.1, gyro_hz=1000.0)
    assert _check_integrates_back(T, s["timestamps"], per_minute_deg=1.0) < 0.05


def test_imu_rates_noise_and_gravity_at_rest(walk):
    t, gyro, accel = walk["imu_time"], walk["gyro"], walk["accel"]
    assert np.all(np.diff(t) >= 0) and t[0] >= walk["timestamps"][0] and t[-1] <= walk["timestamps"][-1]
    assert abs(1.0 / np.median(np.diff(t)) - 200.0) < 1.0  # the gyro's rate; accel is interpolated to it
    rest = t < 1.9  # the standing start: the pose is held
    R = (walk["T_world_waist"][0].astype(np.float64) @ walk["T_waist_camera"] @ walk["T_camera_imu"])[:3, :3]
    up_imu = R.T @ [0.0, 0.0, 1.0]
    mean_accel = accel[rest].mean(0)
    assert np.linalg.norm(mean_accel - GRAVITY * up_imu) < 0.25  # gravity plus a bias of ~0.05 m/s²
    config = ImuConfig()
    expected = config.gyro_noise * np.sqrt(config.gyro_hz)
    assert 0.7 * expected < gyro[rest].std(0).mean() < 1.4 * expected  # white noise only, at rest
    assert np.abs(gyro[rest].mean(0)).max() < 6 * config.gyro_bias  # the session's bias
    source = __import__("json").loads(str(walk["source"]))
    assert source["imu"]["gyro_hz"] == 200.0 and source["standing_start_s"] == 2.0


def test_session_format_2_with_imu_and_format_1_still_loads(tmp_path, walk):
    path = ses.save_session(tmp_path / "imu.npz", walk)
    back = ses.load_session(path)
    assert int(back["format_version"]) == 2 and ses.has_imu(back)
    for key in ses.IMU_KEYS:
        np.testing.assert_array_equal(back[key], walk[key])
    old = {k: v for k, v in walk.items() if k not in ses.IMU_KEYS}
    old["format_version"] = np.asarray(1, np.int32)
    ses.save_session(tmp_path / "v1.npz", old)
    assert not ses.has_imu(ses.load_session(tmp_path / "v1.npz"))
    with pytest.raises(ValueError, match="'imu_time' needs format_version 2"):
        ses.validate_session({**old, "imu_time": walk["imu_time"]}, "v1+imu")
    partial = {k: v for k, v in walk.items() if k != "accel"}
    with pytest.raises(ValueError, match="'accel' is missing"):
        ses.validate_session(partial, "partial")
    backwards = dict(walk, imu_time=walk["imu_time"][::-1].copy())
    with pytest.raises(ValueError, match="'imu_time' goes backwards"):
        ses.validate_session(backwards, "backwards")
    nan = dict(
        walk,
        gyro=np.where(np.arange(len(walk["gyro"]))[:, None] == 3, np.nan, walk["gyro"]).astype(np.float32),
    )
    with pytest.raises(ValueError, match="'gyro' contains NaN"):
        ses.validate_session(nan, "nan")


def test_packer_merges_extra_samples_in_order():
    packer = L.ImuPacker(max_samples=4)
    t = 10.0 + np.arange(10) * 0.005
    gyro = np.tile([0.0, 0.0, 1.0], (10, 1)) * np.arange(10)[:, None]
    accel = np.tile([0.0, 0.0, GRAVITY], (10, 1))
    samples, mask = packer.pack(10.05, t, gyro, accel)
    assert mask.sum() == 4
    assert samples[mask, 0].sum() == pytest.approx(0.045, abs=1e-6)  # dt of the first sample is 0
    assert samples[3, 1] == pytest.approx(t[-1] - 10.05, abs=1e-6)
    # samples already packed are not packed again; a frame without samples gets an empty mask
    again, mask2 = packer.pack(10.06, t, gyro, accel)
    assert not mask2.any()
    nxt, mask3 = packer.pack(10.06, [10.055], [[0, 0, 2.0]], [[0, 0, GRAVITY]])
    assert mask3.sum() == 1 and nxt[0, 0] == pytest.approx(0.01, abs=1e-6)


def _tracker(session, model=None, imu=True):
    return L.make_tracker(
        session["template"],
        session["T_waist_camera"],
        fps=float(session["fps"]),
        model=model,
        T_camera_imu=session["T_camera_imu"] if imu else None,
    )


def _imu_tuple(s):
    return s["imu_time"], s["gyro"], s["accel"]


def test_step_equals_batch_with_imu_and_falls_back_without(walk):
    import jax

    small = L.LLTConfig(d_foot=16, foot_layers=1, heads=2, mlp_hidden=16, odometry=True, imu=True)
    apply_fn, params = L.init_model(small, jax.random.key(1))
    n = 160
    s = {
        k: (v[:n] if k in ("markers", "marker_visible", "floor_normal_camera", "timestamps") else v)
        for k, v in walk.items()
    }
    # no IMU samples between 2.5 s and 3.5 s: those frames (and until the data is fresh) are vision only
    gap = (s["imu_time"] > 2.5) & (s["imu_time"] < 3.5)
    imu = tuple(a[~gap] for a in _imu_tuple(s))
    for model in (None, (apply_fn, params, small)):
        tracker = _tracker(s, model)
        batch = L.track_batch(
            tracker, s["markers"], s["marker_visible"], s["floor_normal_camera"], s["timestamps"], imu=imu
        )
        stream = L.StreamingTracker(tracker)
        ends = np.searchsorted(imu[0], s["timestamps"], side="right")
        starts = np.concatenate([[0], ends[:-1]])
        omega, valid, trunk = [], [], []
        for i, t in enumerate(s["timestamps"]):
            out = stream.push_markers(
                s["markers"][i],
                s["marker_visible"][i],
                s["floor_normal_camera"][i],
                t,
                imu=tuple(a[starts[i] : ends[i]] for a in imu),
            )
            omega.append(float(out.angular_speed))
            valid.append(bool(out.imu_valid))
            trunk.append(np.asarray(out.T_world_waist))
        np.testing.assert_allclose(omega, np.asarray(batch.angular_speed), atol=1e-4)
        np.testing.assert_allclose(np.stack(trunk), np.asarray(batch.T_world_waist), atol=1e-4)
        np.testing.assert_array_equal(valid, np.asarray(batch.imu_valid))
        t = s["timestamps"]
        in_gap = (t > 2.5 + _imu.STALE_S) & (t < 3.5)
        assert not np.any(np.asarray(batch.imu_valid)[in_gap]) and np.all(
            np.asarray(batch.imu_valid)[t > 4.0]
        )
        assert np.all(np.isfinite(np.asarray(batch.T_world_waist)))
        # in the gap the turn is the model's (vision only): the same as a tracker without IMU there
        vision = L.track_batch(
            _tracker(s, model, imu=False), s["markers"], s["marker_visible"], s["floor_normal_camera"], t
        )
        if model is None:  # the vision model takes no IMU inputs: its own turn, frame for frame
            np.testing.assert_allclose(
                np.asarray(batch.labels)[in_gap], np.asarray(vision.labels)[in_gap], atol=0.05
            )


def test_the_model_ignores_invalid_imu_inputs():
    import jax
    import jax.numpy as jnp

    config = L.LLTConfig(d_foot=16, foot_layers=1, heads=2, mlp_hidden=16, imu=True)
    apply_fn, params = L.init_model(config, jax.random.key(0))
    key = jax.random.key(3)
    feats = jax.random.normal(key, (2, 50, 2, 9))
    vis = jax.random.uniform(jax.random.key(4), (2, 50, 2)) < 0.6
    imu = jax.random.normal(jax.random.key(5), (2, 50, _imu.N_IMU))
    imu_valid = jax.random.uniform(jax.random.key(6), (2, 50)) < 0.5
    a = apply_fn(params, feats, vis, L.ModelInputs(imu=imu, imu_valid=imu_valid))
    b = apply_fn(
        params, feats, vis, L.ModelInputs(imu=jnp.where(imu_valid[..., None], imu, 1e3), imu_valid=imu_valid)
    )
    np.testing.assert_allclose(np.asarray(a), np.asarray(b), atol=1e-6)
    none = apply_fn(params, feats, vis)
    off = apply_fn(params, feats, vis, L.ModelInputs(imu=imu, imu_valid=jnp.zeros((2, 50), bool)))
    np.testing.assert_allclose(np.asarray(none), np.asarray(off), atol=1e-6)
    assert not np.allclose(np.asarray(a), np.asarray(none))


def test_fusion_beats_vision_on_the_turn_and_heading(walk):
    from training.learn.evaluate import evaluate_sessions

    apply_fn, params, config = L.load_model()
    figures = {}
    for imu in (False, True):
        report, _ = evaluate_sessions(apply_fn, params, config, [walk], ["walk"], progress=False, imu=imu)
        assert report["imu"] is imu
        figures[imu] = report
    fused, vision = figures[True], figures[False]
    for name, c in fused["classes"].items():
        if c["angular_frames"] > 50:
            assert c["angular_in_tolerance"] > 0.9, (name, c)
            assert c["angular_mae_radps"] < vision["classes"][name]["angular_mae_radps"]
    assert fused["trajectory"]["heading_drift_deg_per_min"] < 3.0
    assert fused["trajectory"]["drift_pct"] < vision["trajectory"]["drift_pct"]


def test_tracker_refuses_bad_imu_arguments(walk, capsys):
    from training.app.cli import main

    tracker = _tracker(walk)
    state = L.init_state(tracker)
    args = (walk["markers"][0], walk["marker_visible"][0], walk["floor_normal_camera"][0], 0.0)
    with pytest.raises(ValueError, match=r"imu_samples must be \(16, 8\) and imu_mask \(16,\)"):
        L.tracker_step(tracker, state, *args, np.zeros((8, 8)), np.zeros(8, bool))
    state, out = L.tracker_step(tracker, state, *args)  # no samples this frame: not valid, still finite
    assert not bool(out.imu_valid) and np.all(np.isfinite(np.asarray(out.T_world_waist)))
    with pytest.raises(ValueError, match="imu_turn must be 'auto', 'gyro', 'model' or 'blend', got 'fast'"):
        L.make_tracker(walk["template"], walk["T_waist_camera"], fps=30.0, imu_turn="fast")
    scaled = np.diag([2.0, 2.0, 2.0, 1.0])
    with pytest.raises(ValueError, match="T_camera_imu must be a rigid transform"):
        L.make_tracker(walk["template"], walk["T_waist_camera"], fps=30.0, T_camera_imu=scaled)
    assert main(["import-bvh", "x.bvh", "--out", "o", "--standing-start", "-1"]) == 2
    assert "--standing-start must be 0 to 60 seconds, got -1.0" in capsys.readouterr().err


def test_bad_rows_and_late_frames_lose_nothing(walk):
    """A NaN in a row the mask leaves out changes nothing; a late (dropped) frame's samples go to the next
    frame; IMU samples for a tracker without IMU are refused."""
    tracker = _tracker(walk)
    t, it = walk["timestamps"], walk["imu_time"]
    frame = lambda i: (walk["markers"][i], walk["marker_visible"][i], walk["floor_normal_camera"][i])
    part = lambda a, b: tuple(x[(it > a) & (it <= b)] for x in _imu_tuple(walk))
    # the masked-out row with a NaN: the same step as without it
    packer = L.ImuPacker()
    samples, mask = packer.pack(t[1], *part(t[0], t[1]))
    poisoned = samples.copy()
    poisoned[-1] = np.nan
    state = L.init_state(tracker)
    a_state, a = L.tracker_step(tracker, state, *frame(1), t[1], samples, mask)
    b_state, b = L.tracker_step(tracker, state, *frame(1), t[1], poisoned, mask)
    for x, y in zip(jax_leaves(a_state), jax_leaves(b_state), strict=True):
        np.testing.assert_array_equal(x, y)
    assert np.all(np.isfinite(jax_leaves(b_state)[0]))
    # a late frame between frames 10 and 11 brings samples; they are fused with frame 11's
    one, two = L.StreamingTracker(tracker), L.StreamingTracker(tracker)
    for i in range(11):
        for stream in (one, two):
            stream.push_markers(*frame(i), t[i], imu=part(t[i - 1] if i else -1.0, t[i]))
    middle = 0.5 * (t[10] + t[11])
    assert one.push_markers(*frame(10), t[9], imu=part(t[10], middle)) is None  # late: dropped
    out_one = one.push_markers(*frame(11), t[11], imu=part(middle, t[11]))
    out_two = two.push_markers(*frame(11), t[11], imu=part(t[10], t[11]))
    np.testing.assert_allclose(
        np.asarray(out_one.T_world_waist), np.asarray(out_two.T_world_waist), atol=1e-6
    )
    assert one.dropped == 1
    vision = L.StreamingTracker(_tracker(walk, imu=False))
    with pytest.raises(ValueError, match="IMU samples given to a tracker without IMU"):
        vision.push_markers(*frame(0), t[0], imu=part(-1.0, t[0]))
    with pytest.raises(ValueError, match="gyro must be \\(K, 3\\) for K = 5 timestamps"):
        L.pack_session_imu(t, it[:5], walk["gyro"][:4], walk["accel"][:5])


def jax_leaves(tree):
    import jax

    return [np.asarray(x) for x in jax.tree_util.tree_leaves(tree)]
