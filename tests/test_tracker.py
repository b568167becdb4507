"""The streaming tracker (llt_jax._tracker): stream == batch, no recompilation, lost feet, gaps."""

from __future__ import annotations

import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import kinematics as kin
import llt_jax as L
from training.data.simulated import simulate_session


@pytest.fixture(scope="module")
def session():
    return simulate_session(11, 0.25)  # 15 s at 25 fps: stand, then walking


@pytest.fixture(scope="module")
def model():
    return L.load_model()


@pytest.fixture(scope="module")
def tracker(session, model):
    skeleton = kin.skeleton_from_subject(json.loads(str(session["subject"])))
    return L.make_tracker(
        session["template"],
        session["T_waist_camera"],
        fps=float(session["fps"]),
        skeleton=skeleton,
        model=model,
    )


def _stream(tracker, markers, visible, normals, times):
    state = L.init_state(tracker)
    outs = []
    for i in range(len(times)):
        state, out = L.tracker_step(tracker, state, markers[i], visible[i], normals[i], np.float32(times[i]))
        outs.append(out)
    return state, jax.tree.map(lambda *xs: np.stack(xs), *outs)


def test_stream_equals_batch_and_compiles_once(session, tracker):
    args = (session["markers"], session["marker_visible"], session["floor_normal_camera"])
    times = session["timestamps"] - session["timestamps"][0]
    compiles = []

    def count(event, duration, **kwargs):
        if "backend_compile" in event:
            compiles.append(event)

    jax.monitoring.register_event_duration_secs_listener(count)
    try:
        _stream(tracker, *(a[:3] for a in args), times[:3])
        first = len(compiles)
        state, stream = _stream(tracker, *args, times)
        assert first >= 1 and len(compiles) == first, "tracker_step compiled again after its first frame"
    finally:
        jax.monitoring.unregister_event_duration_listener(count)
    batch = L.track_batch(tracker, *args, session["timestamps"])
    np.testing.assert_allclose(stream.labels, batch.labels, atol=2e-5)
    np.testing.assert_allclose(stream.T_world_waist, batch.T_world_waist, atol=1e-4)
    # Joint angles: float rounding differs between the scan and the step; near a straight knee the hip and
    # ankle pitch trade off along an ill-conditioned direction, so compare angles loosely, the feet's positions
    # tightly (2 mm) and their orientations to 0.3 degrees (5e-3 per matrix entry).
    np.testing.assert_allclose(stream.q, batch.q, atol=2e-3)
    np.testing.assert_allclose(stream.Ts_world_foot[..., :3, 3], batch.Ts_world_foot[..., :3, 3], atol=2e-3)
    np.testing.assert_allclose(stream.Ts_world_foot[..., :3, :3], batch.Ts_world_foot[..., :3, :3], atol=5e-3)
    np.testing.assert_array_equal(stream.fit_kind, batch.fit_kind)
    # the contact lock runs the same in both (and does run: feet are planted in most frames of a walk)
    np.testing.assert_array_equal(stream.contact, batch.contact)
    assert 0.3 < np.mean(batch.contact) < 0.95
    np.testing.assert_allclose(stream.Ts_waist_foot[..., :3, 3], batch.Ts_waist_foot[..., :3, 3], atol=1e-4)
    assert int(state.frames) == len(times)
    # the offline evaluation is causal: exactly the tracker's estimates, first frames included
    from training.learn.evaluate import predict_session, session_dt

    apply_fn, params, config = L.load_model()
    offline = predict_session(apply_fn, params, config, session, imu=False)  # the vision-only tracker
    np.testing.assert_allclose(offline[:, :2], batch.labels[:, :2], atol=1e-6)
    np.testing.assert_allclose(
        offline[:, 2], np.asarray(batch.angular_speed) * session_dt(session), atol=1e-6
    )


def test_trajectory_follows_the_walk(session, tracker):
    out = L.track_batch(
        tracker,
        session["markers"],
        session["marker_visible"],
        session["floor_normal_camera"],
        session["timestamps"],
    )
    true = session["T_world_waist"][:, :2, 3] - session["T_world_waist"][0, :2, 3]
    walked = np.linalg.norm(np.diff(true, axis=0), axis=1).sum()
    est = np.asarray(out.T_world_waist)[:, :2, 3]
    est_walked = np.linalg.norm(np.diff(est, axis=0), axis=1).sum()
    assert walked > 5.0
    assert abs(est_walked - walked) < 0.35 * walked, (est_walked, walked)
    # the avatar's feet are where the IK was asked to put them (reachable targets)
    F = kin.foot_poses(tracker.skeleton, out.q)
    dp = np.linalg.norm(np.asarray(F[..., :3, 3] - out.Ts_waist_foot[..., :3, 3]), axis=-1)
    assert np.median(dp) < 1e-3, np.median(dp)
    assert np.all(np.isfinite(np.asarray(out.q)))
    q = np.asarray(out.q)
    assert np.all(q >= np.asarray(tracker.skeleton.lower) - 1e-5) and np.all(
        q <= np.asarray(tracker.skeleton.upper) + 1e-5
    )
    # height and tilt: the waist stays upright and at standing height
    np.testing.assert_allclose(np.asarray(out.T_world_waist)[:, 2, 3], float(tracker.waist_height), atol=1e-5)
    assert np.all(np.asarray(out.T_world_waist)[:, 2, 2] > np.cos(np.deg2rad(20)))


def test_starts_with_no_feet_and_loses_them_for_seconds(session, tracker):
    visible = session["marker_visible"].copy()
    visible[:60] = False  # begins with no feet in view (2.4 s)
    visible[200:300] = False  # both feet hidden for 4 s mid-walk
    markers = np.where(visible[..., None], session["markers"], np.nan)  # hidden markers may be NaN
    out = L.track_batch(tracker, markers, visible, session["floor_normal_camera"], session["timestamps"])
    for leaf in jax.tree.leaves(out):
        assert np.all(np.isfinite(np.asarray(leaf, np.float64)))
    assert np.all(np.asarray(out.fit_kind)[:60] == 0)
    # with no foot ever seen the feet are the neutral stance
    np.testing.assert_allclose(
        out.Ts_waist_foot[:60], np.broadcast_to(tracker.Ts_neutral, (60, 2, 4, 4)), atol=1e-5
    )
    # after seconds out of view a foot has settled into the neutral stance (horizon 0.3 s, decay 0.4 s)
    np.testing.assert_allclose(out.Ts_waist_foot[299, :, :3, 3], tracker.Ts_neutral[:, :3, 3], atol=0.01)
    # and is tracked again at once when it reappears: the IK target is the fitted pose, not the extrapolation
    kind = np.asarray(out.fit_kind)
    for f in range(2):
        i = 300 + int(np.flatnonzero(kind[300:, f] > 0)[0])
        fit = L.fit_feet(markers[i], visible[i], session["template"], session["floor_normal_camera"][i])
        T_camera_foot = kin.geometry.make_transform(fit.R_camera_foot[f], fit.t_camera_foot[f])
        np.testing.assert_allclose(
            out.Ts_waist_foot[i, f],
            np.asarray(session["T_waist_camera"]) @ np.asarray(T_camera_foot),
            atol=1e-4,
        )
        assert np.linalg.norm(out.Ts_waist_foot[i, f, :3, 3] - tracker.Ts_neutral[f, :3, 3]) > 0.02


def _constant_model(labels):
    def apply_fn(params, features, visible, inputs=None, last_only=False):
        n = 1 if last_only else features.shape[-3]
        return jnp.broadcast_to(jnp.asarray(labels, jnp.float32), (*features.shape[:-3], n, 3))

    return apply_fn, {}, L.LLTConfig()


def test_integration_uses_real_time_steps(session):
    # A model (of a 25 fps rate) that always answers 1 m/s forward, 0.02 rad per frame (0.5 rad/s): with
    # gaps in the timestamps the trunk must move by the time that really passed.
    tracker = L.make_tracker(
        session["template"],
        session["T_waist_camera"],
        fps=25.0,
        model=_constant_model([1.0, 0.0, 0.02]),
        model_fps=25.0,
    )
    times = np.cumsum(np.r_[0.0, np.full(29, 0.04), [0.4], np.full(19, 0.04), [1.0], np.full(9, 0.04)])
    T = len(times)
    m, v, n = (session[k][:T] for k in ("markers", "marker_visible", "floor_normal_camera"))
    _, stream = _stream(tracker, m, v, n, times)
    batch = L.track_batch(tracker, m, v, n, times)
    yaw = 0.5 * times  # omega * t
    np.testing.assert_allclose(
        np.asarray(kin.geometry.yaw_of(stream.T_world_waist[:, :3, :3])),
        kin.geometry.wrap_angle(yaw),
        atol=1e-4,
    )
    # the path: p(t) = integral of R(yaw) (1, 0), stepping with the heading at the start of each step
    steps = np.diff(times)[:, None] * np.stack([np.cos(yaw[:-1]), np.sin(yaw[:-1])], -1)
    expected = np.concatenate([np.zeros((1, 2)), np.cumsum(steps, 0)])
    np.testing.assert_allclose(stream.T_world_waist[:, :2, 3], expected, atol=1e-4)
    np.testing.assert_allclose(batch.T_world_waist[:, :2, 3], expected, atol=1e-4)


def test_planted_feet_stay_put_while_the_trunk_estimate_drifts(session):
    # The session starts standing still (2.2 s); a model that answers 5 cm/s forward makes the trunk drift.
    # Held feet stay where they touched down (the IK reaches them); unheld ones slide with the trunk.
    stand = int(np.flatnonzero(session["segment"] != 0)[0]) - 10  # the feet start moving a little before
    assert stand / float(session["fps"]) > 1.8
    args = [session[k][:stand] for k in ("markers", "marker_visible", "floor_normal_camera", "timestamps")]
    feet = {}
    for plant in (True, False):
        tracker = L.make_tracker(
            session["template"],
            session["T_waist_camera"],
            fps=float(session["fps"]),
            skeleton=kin.skeleton_from_subject(json.loads(str(session["subject"]))),
            model=_constant_model([0.05, 0.0, 0.0]),
            plant_feet=plant,
        )
        out = L.track_batch(tracker, *args)
        feet[plant] = out
    held, free = feet[True], feet[False]
    assert held.contact[5:].all() and not free.contact.any()
    xy = np.asarray(held.Ts_world_foot)[5:, :, :2, 3]
    drift = 0.05 * (args[3][-1] - args[3][5])  # the trunk moved this far over the standing frames
    assert drift > 0.07
    assert np.abs(xy - xy[0]).max() < 0.002, np.abs(xy - xy[0]).max()  # within 2 mm, IK included
    slid = np.linalg.norm(
        np.asarray(free.Ts_world_foot)[-1, :, :2, 3] - np.asarray(free.Ts_world_foot)[5, :, :2, 3], axis=-1
    )
    assert np.all(slid > 0.7 * drift), (slid, drift)  # the drift, and the standing body's own sway
    # the unlocked tracker's IK targets are the fitted feet themselves
    T_fit = kin.geometry.make_transform(
        *(lambda f: (f.R_camera_foot, f.t_camera_foot))(
            L.fit_feet(args[0][-1], args[1][-1], session["template"], args[2][-1])
        )
    )
    np.testing.assert_allclose(
        free.Ts_waist_foot[-1], np.asarray(session["T_waist_camera"]) @ np.asarray(T_fit), atol=1e-4
    )


def test_streaming_tracker_wrapper_and_errors(session, tracker):
    stream = L.StreamingTracker(tracker)
    epoch = 1.7e9  # camera timestamps in seconds since 1970: float32 would lose them
    outs = [
        stream.push_markers(
            session["markers"][i],
            session["marker_visible"][i],
            session["floor_normal_camera"][i],
            epoch + 0.04 * i,
        )
        for i in range(5)
    ]
    np.testing.assert_allclose([float(o.time) for o in outs], 0.04 * np.arange(5), atol=1e-6)
    # a late frame (timestamp going backwards) is dropped, not an error in the middle of a live run
    args5 = (session["markers"][5], session["marker_visible"][5], session["floor_normal_camera"][5])
    assert stream.push_markers(*args5, epoch) is None and stream.dropped == 1
    same = stream.push_markers(*args5, epoch + 0.16)  # an equal timestamp: a zero time step
    np.testing.assert_allclose(same.T_world_waist[:2, 3], outs[-1].T_world_waist[:2, 3], atol=1e-6)

    with pytest.raises(ValueError, match="template must be"):
        L.make_tracker(np.zeros((3, 3)), np.eye(4), fps=25.0, model=_constant_model([0, 0, 0]))
    with pytest.raises(ValueError, match="fps"):
        L.make_tracker(session["template"], np.eye(4), fps=0.0, model=_constant_model([0, 0, 0]))
    bad_template = np.array(session["template"], copy=True)
    bad_template[1, 2, 0] = np.nan
    with pytest.raises(ValueError, match="template holds a value that is not finite"):
        L.make_tracker(bad_template, np.eye(4), fps=25.0, model=_constant_model([0, 0, 0]))
    with pytest.raises(ValueError, match="T_waist_camera must be a rigid transform"):
        L.make_tracker(session["template"], 2 * np.eye(4), fps=25.0, model=_constant_model([0, 0, 0]))
    times = session["timestamps"][:10].copy()
    times[5] = times[2]
    with pytest.raises(ValueError, match="backwards at frame 5"):
        L.track_batch(
            tracker,
            session["markers"][:10],
            session["marker_visible"][:10],
            session["floor_normal_camera"][:10],
            times,
        )
    with pytest.raises(ValueError, match="markers must be"):
        L.track_batch(
            tracker,
            session["markers"][:10, 0],
            session["marker_visible"][:10],
            session["floor_normal_camera"][:10],
            times,
        )


_COMPILE_COUNT = """
import jax, numpy as np
import llt_jax as L
from training.data.simulated import simulate_session
print("CACHE", L.enable_compilation_cache())  # $LLT_JAX_CACHE_DIR, set by the test
compiles = []
jax.monitoring.register_event_duration_secs_listener(
    lambda e, d, **k: compiles.append(e) if "backend_compile" in e else None
)
s = simulate_session(21, 0.02)
counts = []
# the ways a user calls it: make_tracker twice (the shipped model each time), time as a NumPy float32, a
# Python float, a NumPy float64 and an int, markers as float64 and as float32
for k, t in enumerate([np.float32(0.0), 0.04, np.float64(0.08), 1]):
    if k % 2 == 0:
        tracker = L.make_tracker(s["template"], s["T_waist_camera"], fps=25.0)
        state = L.init_state(tracker)
    n = len(compiles)
    markers = s["markers"][k].astype(np.float64 if k % 2 else np.float32)
    state, out = L.tracker_step(tracker, state, markers, s["marker_visible"][k], s["floor_normal_camera"][k], t)
    jax.block_until_ready(out)
    counts.append(len(compiles) - n)
# the live helper: its own (constant-folded) program, compiled once per tracker, not once per stream
for stream in (L.StreamingTracker(tracker), L.StreamingTracker(tracker)):
    n = len(compiles)
    for k in range(2):
        jax.block_until_ready(stream.push_markers(s["markers"][k], s["marker_visible"][k], s["floor_normal_camera"][k], 0.04 * k))
    counts.append(len(compiles) - n)
print("COMPILES", counts)
"""


def test_the_step_compiles_once_in_a_plain_process(tmp_path):
    # Outside this suite's settings (x64, two host devices) an uncommitted initial state made the second
    # frame compile the step again (~10 s): init_state commits its arrays like the step's outputs. A second
    # make_tracker (the model reloaded) and other time types once compiled it again too.
    import os
    import subprocess
    import sys

    env = {k: v for k, v in os.environ.items() if k not in ("XLA_FLAGS", "JAX_ENABLE_X64", "LLT_JAX_CACHE")}
    env["LLT_JAX_CACHE_DIR"] = str(tmp_path / "cache")
    done = subprocess.run(
        [sys.executable, "-c", _COMPILE_COUNT], capture_output=True, text=True, env=env, timeout=600
    )
    assert done.returncode == 0, done.stderr[-2000:]
    assert "COMPILES [1, 0, 0, 0, 1, 0]" in done.stdout, done.stdout
    # the library's compilation cache kept the step (it compiles in over a second) for the next process
    assert f"CACHE {tmp_path / 'cache'}" in done.stdout
    assert any((tmp_path / "cache").iterdir())


def _step_and_batch_labels(tracker, s):
    """The LLT's labels of session `s` frame by frame through `tracker_step` (T, 3), and `track_batch`'s
    output (trunk only)."""
    args = (s["markers"], s["marker_visible"], s["floor_normal_camera"])
    batch = L.track_batch(tracker, *args, s["timestamps"], legs=False)
    state, labels = L.init_state(tracker), []
    for i, t in enumerate(s["timestamps"] - s["timestamps"][0]):
        state, out = L.tracker_step(tracker, state, *(a[i] for a in args), t)
        labels.append(np.asarray(out.labels))
    return np.stack(labels), batch


@pytest.mark.parametrize("fps", [15.0, 25.0, 50.0, 60.0])
def test_data_at_other_rates_is_resampled_the_same_in_step_and_batch(fps):
    from training.data.simulated import simulate_session

    assert L.resampling(15.0, 30.0) == (2, 1) and L.resampling(60.0, 30.0) == (1, 2)
    assert L.resampling(30.5, 30.0) == (1, 1) and L.resampling(25.0, 30.0) == (6, 5)
    assert L.resampling(50.0, 30.0) == (3, 5) and L.resampling(90.0, 30.0) == (1, 3)
    for rate in (600.0, 700.0, 1000.0, 6.0, 1.0):  # p / q within 1 % of the ratio, whatever the rate
        p, q = L.resampling(rate, 30.0)
        assert p >= 1 and abs(p / q / (30.0 / rate) - 1.0) <= 0.01, (rate, p, q)
    s = simulate_session(4, 0.1, fps=fps)
    tracker = L.make_tracker(s["template"], s["T_waist_camera"], fps=fps)
    assert float(tracker.model_fps) == 30.0 and (tracker.upsample, tracker.downsample) == L.resampling(
        fps, 30.0
    )
    labels, batch = _step_and_batch_labels(tracker, s)
    np.testing.assert_allclose(labels, batch.labels, atol=2e-5)
    np.testing.assert_allclose(batch.angular_speed, np.asarray(batch.labels)[:, 2] * 30.0, rtol=1e-6)


def test_a_streams_compiled_step_goes_with_its_tracker(session):
    """Every stream of a tracker shares one compiled step, kept on the tracker: collected with it."""
    import gc
    import weakref

    tracker = L.make_tracker(
        session["template"], session["T_waist_camera"], fps=30.0, model=_constant_model([0, 0, 0])
    )
    a, b = L.StreamingTracker(tracker), L.StreamingTracker(tracker)
    assert a._step is b._step
    ref = weakref.ref(tracker)
    del tracker, a, b
    gc.collect()
    assert ref() is None


def test_a_rate_input_model_gets_the_cameras_frame_interval_in_step_and_batch():
    """A model with `rate_input` is given the camera's frame interval in model frames (2 at 15 fps, 1.2
    at 25, 1 at 30 and 60): the same in step and batch, and it reaches the model."""
    import dataclasses

    config = L.LLTConfig(d_foot=16, heads=2, mlp_hidden=16, rate_input=True)
    apply_fn, params = L.init_model(config, jax.random.key(0))
    s = simulate_session(4, 0.05, fps=15.0)
    expected = {15.0: 2.0, 25.0: 1.2, 30.0: 1.0, 60.0: 1.0}
    for fps, interval in expected.items():
        t = L.make_tracker(s["template"], s["T_waist_camera"], fps=fps, model=(apply_fn, params, config))
        assert t.stage("llt").frame_interval == pytest.approx(interval)
    tracker = L.make_tracker(s["template"], s["T_waist_camera"], fps=15.0, model=(apply_fn, params, config))
    labels, batch = _step_and_batch_labels(tracker, s)
    np.testing.assert_allclose(labels, batch.labels, atol=2e-5)
    args = (s["markers"], s["marker_visible"], s["floor_normal_camera"])
    without = L.track_batch(
        tracker.replace(dataclasses.replace(tracker.stage("llt"), frame_interval=1.0)),  # as at 30 fps
        *args,
        s["timestamps"],
        legs=False,
    )
    assert np.abs(np.asarray(without.labels) - np.asarray(batch.labels)).max() > 1e-4
