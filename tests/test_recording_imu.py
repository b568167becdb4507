"""IMU samples in recordings (llt_jax.recording): the formats' round trips, the per-frame split, the
RealSense motion streams, bad IMU blocks, and `llt render` of a session with an IMU."""

from __future__ import annotations

import datetime

import numpy as np
import pytest
from test_recording import K, _frames, _realsense_or_skip, _write_realsense_file

from llt_jax.recording import (
    ArraySource,
    ImuSamples,
    RecordingWriter,
    open_recording,
    split_imu,
    unite_imu,
    write_recording,
)
from llt_jax.recording._frame import imu_until

T_CAMERA_IMU = np.array([[1, 0, 0, -0.0302], [0, 1, 0, 0.0074], [0, 0, 1, 0.016], [0, 0, 0, 1]], np.float32)


def _imu(t_frames, rate=200.0, seed=0):
    """Samples at `rate` from before the first frame to after the last, one stamped exactly at frame 1."""
    rng = np.random.default_rng(seed)
    t = np.arange(t_frames[0] - 0.02, t_frames[-1] + 0.03, 1 / rate)
    t = np.sort(np.concatenate([t, [t_frames[1], t_frames[1]]]))  # two samples at frame 1's time
    gyro = rng.normal(size=(len(t), 3)).astype(np.float32)
    accel = (np.array([0.0, -9.81, 0.0]) + 0.1 * rng.normal(size=(len(t), 3))).astype(np.float32)
    return t, gyro, accel


def _expected(t_frames, imu_time):
    """Frame i's samples by brute force: time in (max of earlier frame times, t_i]."""
    out, bound = [], -np.inf
    for t in t_frames:
        keep = (imu_time > bound) & (imu_time <= t) if np.isfinite(t) and t > bound else imu_time < -np.inf
        out.append(np.flatnonzero(keep))
        bound = max(bound, t) if np.isfinite(t) else bound
    return out


def _check_split(frames, t_frames, imu_time, gyro, accel):
    for f, idx in zip(frames, _expected(t_frames, imu_time), strict=True):
        assert isinstance(f.imu, ImuSamples)
        assert f.imu.time.dtype == np.float64 and f.imu.gyro.dtype == f.imu.accel.dtype == np.float32
        np.testing.assert_array_equal(f.imu.time, imu_time[idx])
        np.testing.assert_array_equal(f.imu.gyro, gyro[idx])
        np.testing.assert_array_equal(f.imu.accel, accel[idx])


@pytest.mark.parametrize("name", ["rec", "rec.npz", None])
def test_imu_round_trip_and_split(tmp_path, name):
    colour, depth, t = _frames(n=5)
    imu_time, gyro, accel = _imu(t)
    imu = dict(imu_time=imu_time, gyro=gyro, accel=accel, T_camera_imu=T_CAMERA_IMU)
    if name is None:
        src = ArraySource(colour, depth, t, K, **imu)
    else:
        src = open_recording(write_recording(tmp_path / name, colour, depth, t, K, **imu))
        assert sorted(p.name for p in tmp_path.iterdir()) == [name]  # atomic: no temporary beside it
    assert src.T_camera_imu.dtype == np.float32
    np.testing.assert_array_equal(src.T_camera_imu, T_CAMERA_IMU)
    frames = list(src)
    assert all(f.usable for f in frames)
    _check_split(frames, t, imu_time, gyro, accel)
    # every sample up to the last frame comes back exactly, once; the ones after it are dropped
    got = np.concatenate([f.imu.time for f in frames])
    np.testing.assert_array_equal(got, imu_time[imu_time <= t[-1]])
    assert (imu_time > t[-1]).any() and (imu_time < t[0]).any()
    # the first frame has everything before it; the samples stamped at frame 1 are frame 1's
    assert frames[0].imu.time[0] == imu_time[0]
    np.testing.assert_array_equal(frames[1].imu.time[-2:], [t[1], t[1]])
    assert frames[2].imu.time[0] > t[1]
    assert not frames[1].imu.gyro.flags.writeable  # views of the source's read-only arrays


@pytest.mark.parametrize("name", ["rec", "rec.npz", None])
def test_recordings_without_imu(tmp_path, name):
    colour, depth, t = _frames(n=3)
    if name is None:
        src = ArraySource(colour, depth, t, K)
    else:
        src = open_recording(write_recording(tmp_path / name, colour, depth, t, K))
        if name == "rec":
            assert not (tmp_path / name / "imu.npz").exists()
    assert src.T_camera_imu is None
    assert [f.imu for f in src] == [None] * 3


def test_imu_present_but_empty_gives_zero_samples(tmp_path):
    colour, depth, t = _frames(n=3)
    empty = np.zeros((0, 3), np.float32)
    path = write_recording(
        tmp_path / "rec",
        colour,
        depth,
        t,
        K,
        imu_time=np.zeros(0),
        gyro=empty,
        accel=empty,
        T_camera_imu=np.eye(4),
    )
    src = open_recording(path)
    np.testing.assert_array_equal(src.T_camera_imu, np.eye(4))
    for f in src:
        assert f.imu is not None and f.imu.time.shape == (0,) and f.imu.gyro.shape == (0, 3)


def test_split_edge_cases_and_streaming_agree():
    imu_time = np.array([0.0, 0.1, 0.1, 0.2, 0.3, 0.35, 0.4, 0.5, 0.9])
    gyro = np.arange(27, dtype=np.float32).reshape(9, 3)
    accel = -gyro
    # time repeats, goes back, is NaN, and the last frame comes before the last samples
    frames = np.array([0.1, 0.1, 0.3, 0.25, np.nan, 0.4, 0.45, 0.5])
    split = split_imu(frames, imu_time, gyro, accel)
    want = [[0, 1, 2], [], [3, 4], [], [], [5, 6], [], [7]]
    for s, w in zip(split, want, strict=True):
        np.testing.assert_array_equal(s.time, imu_time[w])
        np.testing.assert_array_equal(s.gyro, gyro[w])
    imu = ImuSamples(imu_time, gyro, accel)
    previous = None
    for s, t, w in zip(split, frames, want, strict=True):
        streamed = imu_until(imu, previous, t)
        np.testing.assert_array_equal(streamed.time, s.time)
        np.testing.assert_array_equal(streamed.gyro, gyro[w])
        np.testing.assert_array_equal(streamed.accel, accel[w])
        previous = t if previous is None else (max(previous, t) if np.isfinite(t) else previous)
    assert split_imu(np.zeros(0), imu_time, gyro, accel) == []
    assert all(len(s.time) == 0 for s in split_imu(frames, np.zeros(0), gyro[:0], accel[:0]))


def test_writer_frame_by_frame_copies_a_source(tmp_path):
    colour, depth, t = _frames(n=4)
    imu_time, gyro, accel = _imu(t)
    src = ArraySource(
        colour, depth, t, K, imu_time=imu_time, gyro=gyro, accel=accel, T_camera_imu=T_CAMERA_IMU
    )
    with RecordingWriter(tmp_path / "copy.npz", K, src.image_size, T_camera_imu=src.T_camera_imu) as w:
        for f in src:
            w.add(f.colour, f.depth, f.timestamp, imu=f.imu)
    copy = list(open_recording(tmp_path / "copy.npz"))
    _check_split(copy, t, imu_time, gyro, accel)
    with RecordingWriter(tmp_path / "bad", K, src.image_size) as w:
        with pytest.raises(ValueError, match="bad: IMU samples need the writer's T_camera_imu"):
            w.add_imu(imu_time, gyro, accel)
    with RecordingWriter(tmp_path / "bad", K, src.image_size, T_camera_imu=np.eye(4)) as w:
        w.add_imu(imu_time[5:], gyro[5:], accel[5:])
        with pytest.raises(ValueError, match="key 'imu_time' goes backwards: a chunk starts"):
            w.add_imu(imu_time[:5], gyro[:5], accel[:5])


def test_bad_imu_raises_naming_file_and_key(tmp_path):
    colour, depth, t = _frames(n=3)
    imu_time, gyro, accel = _imu(t)
    good = dict(imu_time=imu_time, gyro=gyro, accel=accel, T_camera_imu=T_CAMERA_IMU)
    rec = write_recording(tmp_path / "rec", colour, depth, t, K, **good)
    npz = write_recording(tmp_path / "rec.npz", colour, depth, t, K)
    z = dict(np.load(npz))
    nan_accel = accel.copy()
    nan_accel[3, 1] = np.nan
    backwards = imu_time.copy()
    backwards[4] = backwards[2]
    scaled = T_CAMERA_IMU.copy()
    scaled[0, 0] = 2.0
    cases = [
        ({"gyro": gyro[:, :2]}, r"key 'gyro' must be \(K, 3\) \(K = \d+ samples\), got shape \(\d+, 2\)"),
        ({"accel": accel[:-1]}, r"key 'accel' must be \(K, 3\)"),
        ({"imu_time": imu_time[:, None]}, r"key 'imu_time' must be \(K,\)"),
        ({"accel": nan_accel}, "key 'accel' contains NaN or infinite values"),
        ({"imu_time": backwards}, "key 'imu_time' goes backwards at sample 4"),
        ({"gyro": gyro.astype(str)}, "key 'gyro' must hold real numbers"),
        ({"T_camera_imu": scaled}, "key 'T_camera_imu' is not a rigid transform"),
        ({"T_camera_imu": None}, "key 'T_camera_imu' is missing"),
    ]
    for change, message in cases:
        arrays = {k: v for k, v in {**good, **change}.items() if v is not None}
        np.savez(rec / "imu.npz", **arrays)
        with pytest.raises(ValueError, match=f"rec/imu.npz: {message}"):
            open_recording(rec)
        np.savez(npz, **z, **arrays)
        with pytest.raises(ValueError, match=f"rec.npz: {message}"):
            open_recording(npz)
        with pytest.raises(ValueError, match=f"ArraySource: {message}"):
            ArraySource(colour, depth, t, K, **arrays)
        with pytest.raises(ValueError, match=f"write_recording\\(.*out\\): {message}"):
            write_recording(tmp_path / "out", colour, depth, t, K, **arrays)
    assert not (tmp_path / "out").exists()
    (rec / "imu.npz").write_bytes(b"junk")
    with pytest.raises(ValueError, match="rec/imu.npz: not a readable .npz of IMU samples"):
        open_recording(rec)
    np.savez(rec / "imu.npz", something=np.zeros(3))
    with pytest.raises(ValueError, match="rec/imu.npz: no IMU keys"):
        open_recording(rec)


def test_unite_imu_interpolates_the_accel_to_the_gyro():
    gyro_t = np.arange(0.0, 0.1, 1 / 200)  # 200 Hz
    accel_t = np.arange(0.012, 0.08, 1 / 250)  # 250 Hz, starting later and ending sooner
    accel = np.stack([2.0 * accel_t, np.full_like(accel_t, -9.81), np.zeros_like(accel_t)], -1)
    gyro = np.tile([0.1, -0.2, 0.3], (len(gyro_t), 1))
    order = np.random.default_rng(0).permutation(len(accel_t))  # put in time order first
    t, g, a = unite_imu(gyro_t, gyro, accel_t[order], accel[order])
    np.testing.assert_array_equal(t, gyro_t)
    np.testing.assert_array_equal(g, gyro.astype(np.float32))
    assert a.dtype == np.float32
    inside = (gyro_t >= accel_t[0]) & (gyro_t <= accel_t[-1])
    np.testing.assert_allclose(a[inside, 0], 2.0 * gyro_t[inside], atol=1e-6)
    np.testing.assert_allclose(a[~inside & (gyro_t < accel_t[0]), 0], 2.0 * accel_t[0], atol=1e-6)  # nearest
    np.testing.assert_allclose(a[~inside & (gyro_t > accel_t[-1]), 0], 2.0 * accel_t[-1], atol=1e-6)
    np.testing.assert_allclose(a[:, 1], -9.81, atol=1e-6)
    assert unite_imu(gyro_t, gyro, np.zeros(0), np.zeros((0, 3)))[0].shape == (0,)


def test_T_camera_imu_from_the_extrinsics():
    rs = _realsense_or_skip()
    from llt_jax.recording._realsense import _T_camera_imu

    R = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])  # 90 degrees about z
    e = rs.extrinsics()
    e.rotation, e.translation = R.T.ravel().tolist(), [0.01, -0.02, 0.03]  # librealsense: column-major

    class Profile:
        def __init__(self, extrinsics):
            self.extrinsics = extrinsics

        def get_extrinsics_to(self, other):
            if self.extrinsics is None:
                raise RuntimeError("Requested extrinsics are not available!")
            return self.extrinsics

    T = _T_camera_imu(Profile(e), None)
    assert T.dtype == np.float32
    np.testing.assert_allclose(T[:3, :3], R, atol=1e-7)
    np.testing.assert_allclose(T[:3, 3], [0.01, -0.02, 0.03], atol=1e-7)
    np.testing.assert_array_equal(_T_camera_imu(Profile(None), None), np.eye(4))


def _count_video_frames(rs, path):
    """How many colour + depth pairs the file holds (timestamps in both), read without the motion streams."""
    dev = rs.context().load_device(str(path))
    dev.as_playback().set_real_time(False)
    queue = rs.frame_queue(1024, keep_frames=True)
    sensors = []
    dev.as_playback().pause()  # as the reader does: no frame played before every sensor has started
    for sensor in dev.query_sensors():
        video = [
            p for p in sensor.get_stream_profiles() if p.stream_type() in (rs.stream.depth, rs.stream.color)
        ]
        if video:
            sensor.open(video)
            sensor.start(queue)
            sensors.append(sensor)
    dev.as_playback().seek(datetime.timedelta(0))
    dev.as_playback().resume()
    stamps = {rs.stream.depth: set(), rs.stream.color: set()}
    while True:
        ok, f = queue.try_wait_for_frame(1000)
        if not ok:
            break
        stamps[f.get_profile().stream_type()].add(f.get_timestamp())
    for sensor in sensors:
        sensor.stop()
        sensor.close()
    return len(stamps[rs.stream.depth] & stamps[rs.stream.color])


def test_realsense_recording_with_imu(tmp_path):
    rs = _realsense_or_skip()
    n, h, w = 8, 24, 32
    colour, depth, _ = _frames(n=n, h=h, w=w)
    depth[:] = (1000 + 10 * np.arange(n))[:, None, None]  # each frame's depth names it
    t_ms = 1000.0 + np.arange(n) * 1000 / 30
    # gyro at 200 Hz from before the first frame to after the last; accel at 250 Hz over less than that
    gyro_ms = np.arange(t_ms[0] - 12.0, t_ms[-1] + 20.0, 5.0)
    gyro_ms = np.sort(np.append(gyro_ms, t_ms[2]))  # and one stamped exactly at frame 2's time
    gyro = np.stack(
        [np.full_like(gyro_ms, 0.5), np.arange(len(gyro_ms)) * 0.01, np.full_like(gyro_ms, -0.25)], -1
    )
    accel_ms = np.arange(t_ms[0] - 3.0, t_ms[-1] - 10.0, 4.0)
    accel = np.stack(
        [0.002 * (accel_ms - 1000.0), np.full_like(accel_ms, -9.81), np.zeros_like(accel_ms)], -1
    )
    motion = {"gyro": (gyro_ms, gyro), "accel": (accel_ms, accel)}
    path = _write_realsense_file(rs, tmp_path, "imu", colour, depth, t_ms, motion=motion)
    with open_recording(path) as src:
        # a software device records no motion extrinsics (librealsense registers them for video streams
        # only): identity, as for a real recording without them
        np.testing.assert_array_equal(src.T_camera_imu, np.eye(4, dtype=np.float32))
        frames = list(src)
    # the motion streams make no video frame go missing
    assert len(frames) == _count_video_frames(rs, path) >= n - 1, len(frames)
    previous = -np.inf
    for f in frames:
        assert f.usable, f.problem
        i = (int(f.depth[0, 0]) - 1000) // 10
        np.testing.assert_array_equal(f.depth, depth[i])
        assert f.timestamp == pytest.approx(t_ms[i] / 1000.0, abs=1e-9)
        want = np.flatnonzero((gyro_ms / 1000.0 > previous) & (gyro_ms <= t_ms[i]))
        np.testing.assert_allclose(f.imu.time, gyro_ms[want] / 1000.0, rtol=0, atol=1e-9)
        np.testing.assert_allclose(f.imu.gyro, gyro[want], rtol=1e-6)
        a = np.interp(gyro_ms[want], accel_ms, accel[:, 0])  # nearest outside the accel's span
        np.testing.assert_allclose(f.imu.accel[:, 0], a, atol=1e-5)
        np.testing.assert_allclose(f.imu.accel[:, 1], -9.81, atol=1e-5)
        previous = f.timestamp
    assert frames[0].imu.time[0] == pytest.approx(gyro_ms[0] / 1000.0)  # the first frame has all before it
    at_frame_2 = next(f for f in frames if f.timestamp == pytest.approx(t_ms[2] / 1000.0))
    assert at_frame_2.imu.time[-1] == pytest.approx(t_ms[2] / 1000.0, abs=1e-9)
    assert sum(len(f.imu.time) for f in frames) == (gyro_ms <= t_ms[-1]).sum()  # none lost, none twice
    # a second pass over the same source gives the same
    with open_recording(path) as src:
        again = list(src)
    assert [len(f.imu.time) for f in again] == [len(f.imu.time) for f in frames]


def test_render_carries_the_session_imu(tmp_path):
    """`llt render` of a session with IMU samples: the recording carries those of its frames."""
    from training.app.cli import main
    from training.data.session import save_session
    from training.data.simulated import simulate_session
    from training.sim.observe import ObservationNoise
    from training.sim.render import session_window

    session = simulate_session(
        0, 1.0, fps=10.0, plan=(("stand", 1.0, 0.0, 0.0),), noise=ObservationNoise.ideal()
    )
    t = session["timestamps"]
    imu_time = np.arange(t[0] - 0.05, t[-1] + 0.05, 1 / 200)
    rng = np.random.default_rng(0)
    session = {k: v for k, v in session.items() if k not in ("imu_time", "gyro", "accel", "T_camera_imu")}
    session.update(
        format_version=np.asarray(2, np.int32),
        imu_time=imu_time,
        gyro=rng.normal(size=(len(imu_time), 3)).astype(np.float32),
        accel=rng.normal(size=(len(imu_time), 3)).astype(np.float32),
        T_camera_imu=T_CAMERA_IMU,
    )
    window = session_window(session, t[3] - t[0], t[5] - t[3])  # frames 3 and 4, their samples
    np.testing.assert_array_equal(window["timestamps"], t[3:5])
    np.testing.assert_array_equal(window["imu_time"], imu_time[(imu_time > t[2]) & (imu_time <= t[4])])
    save_session(tmp_path / "s.npz", session)
    out = tmp_path / "rec"
    assert (
        main(["render", str(tmp_path / "s.npz"), "--out", str(out), "--start", "0.3", "--seconds", "0.2"])
        == 0
    )
    src = open_recording(out)
    np.testing.assert_array_equal(src.T_camera_imu, T_CAMERA_IMU)
    frames = list(src)
    np.testing.assert_array_equal([f.timestamp for f in frames], t[3:5])
    # each frame has the samples it had in the whole session
    for f, s in zip(frames, split_imu(t, imu_time, session["gyro"], session["accel"])[3:5], strict=True):
        np.testing.assert_array_equal(f.imu.time, s.time)
        np.testing.assert_array_equal(f.imu.gyro, s.gyro)
    np.testing.assert_array_equal(src.ground_truth["session.imu_time"], window["imu_time"])
