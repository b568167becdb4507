"""Session files: validation with errors naming the file and key, atomic deterministic writes,
build_session from any Motion, and the `llt simulate` command end to end."""

from __future__ import annotations

import json
import zipfile

import numpy as np
import pytest

import llt_jax as L
from training.app.cli import main
from training.data import session as ses
from training.data import simulated
from training.sim import simulator as sim


@pytest.fixture(scope="module")
def session() -> dict[str, np.ndarray]:
    return simulated.simulate_session(9, minutes=0.2)


def test_round_trip_and_deterministic_bytes(tmp_path, session):
    path = ses.save_session(tmp_path / "s.npz", session)
    loaded = ses.load_session(path)
    assert set(loaded) == set(session)
    for key, value in session.items():
        np.testing.assert_array_equal(loaded[key], value, err_msg=key)
        assert loaded[key].dtype == value.dtype, key
    again = ses.save_session(tmp_path / "t.npz", session)
    assert path.read_bytes() == again.read_bytes()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["s.npz", "t.npz"]  # no temporary files left
    assert str(loaded["label_heading"]) == "raw"
    source = json.loads(str(loaded["source"]))
    assert source["generator"] == "training.sim.simulator" and source["smoothing_window"] == 0
    subject = json.loads(str(loaded["subject"]))
    assert {"leg_length", "hip_width", "foot_length", "shoe_size_eu"} <= set(subject)


def _write_raw(path, arrays):
    np.savez(path, **arrays)
    return path


@pytest.mark.parametrize(
    ("change", "message"),
    [
        (lambda a: a.pop("markers"), "missing key 'markers'"),
        (lambda a: a.update(markers=a["markers"][:, :1]), "key 'markers' has shape"),
        (
            lambda a: a.update(marker_visible=a["marker_visible"].astype(np.int8)),
            "key 'marker_visible' has dtype",
        ),
        (lambda a: a.update(format_version=np.asarray(3, np.int32)), "key 'format_version'"),
        (lambda a: a.update(labels=a["labels"][:-1]), "key 'labels' has shape"),
        (lambda a: a.update(label_heading=np.asarray("wobbly")), "key 'label_heading'"),
        (lambda a: a.update(segment=a["segment"] + np.int8(7)), "key 'segment'"),
        (lambda a: a.update(subject=np.asarray("{not json")), "key 'subject'"),
        (lambda a: a.update(fps=np.asarray(25.0)), "key 'fps' has dtype"),
        (lambda a: a.update(legs_world=a["legs_world"][:, :, :2]), "key 'legs_world'"),
        (lambda a: a["template"].__setitem__((0, 1, 2), np.nan), "key 'template' contains NaN"),
        (lambda a: a["T_waist_camera"].__setitem__((0, 3), np.inf), "key 'T_waist_camera' contains NaN"),
        (lambda a: a["intrinsics"].__setitem__(0, np.nan), "key 'intrinsics' contains NaN"),
    ],
)
def test_bad_files_name_the_file_and_key(tmp_path, session, change, message):
    arrays = {k: np.array(v, copy=True) for k, v in session.items()}
    change(arrays)
    path = _write_raw(tmp_path / "bad.npz", arrays)
    with pytest.raises(ValueError, match=message) as info:
        ses.load_session(path)
    assert "bad.npz" in str(info.value)
    with pytest.raises(ValueError, match=message):  # the writer refuses it too, and writes nothing
        ses.save_session(tmp_path / "refused.npz", arrays)
    assert not (tmp_path / "refused.npz").exists()


def test_unreadable_files(tmp_path):
    with pytest.raises(FileNotFoundError, match="nothing.npz"):
        ses.load_session(tmp_path / "nothing.npz")
    (tmp_path / "junk.npz").write_bytes(b"not a zip file")
    with pytest.raises(ValueError, match="junk.npz: not a .npz session file \\(not a zip archive\\)"):
        ses.load_session(tmp_path / "junk.npz")
    np.savez(tmp_path / "pickled.npz", markers=np.array([{"a": 1}], dtype=object))
    with pytest.raises(ValueError, match="pickled.npz"):
        ses.load_session(tmp_path / "pickled.npz")


def test_failed_write_keeps_the_old_file(tmp_path, session, monkeypatch):
    path = ses.save_session(tmp_path / "s.npz", session)
    before = path.read_bytes()

    def boom(*args, **kwargs):
        raise OSError("disk full")

    monkeypatch.setattr(np.lib.format, "write_array", boom)
    with pytest.raises(OSError, match="disk full"):
        ses.save_session(path, session)
    assert path.read_bytes() == before
    assert [p.name for p in tmp_path.iterdir()] == ["s.npz"]


def test_build_session_from_any_motion():
    """A Motion built by hand (as BVH import does) goes through the same camera and labels."""
    n = 60
    T_world_waist = np.tile(np.eye(4), (n, 1, 1))
    T_world_waist[:, 0, 3] = np.arange(n) * 0.04  # 1 m/s forward at 25 fps
    T_world_waist[:, 2, 3] = 0.92
    T_world_foot = np.tile(np.eye(4), (n, 2, 1, 1))
    T_world_foot[:, :, 0, 3] = T_world_waist[:, None, 0, 3] - 0.05
    T_world_foot[:, :, 1, 3] = [0.09, -0.09]
    T_world_foot[:, :, 2, 3] = 0.1
    motion = sim.Motion(
        T_world_waist=T_world_waist,
        T_world_foot=T_world_foot,
        legs_world=None,
        segment=np.ones(n, np.int8),
        fps=25.0,
        subject={"leg_length": 0.8, "source": "hand-made"},
    )
    rig = L.CameraRig.default()
    s = ses.build_session(motion, rig, L.shoe_template(), np.random.default_rng(0), source={"bvh": "x.bvh"})
    ses.validate_session(s)
    assert "legs_world" not in s
    np.testing.assert_allclose(s["labels"][:-1], np.tile([1.0, 0.0, 0.0], (n - 1, 1)), atol=1e-5)
    smoothed = ses.build_session(
        motion, rig, L.shoe_template(), np.random.default_rng(0), smoothing_window=28
    )
    assert str(smoothed["label_heading"]) == "smoothed"
    assert json.loads(str(smoothed["source"]))["smoothing_window"] == 28
    stats = ses.session_stats(s)
    assert stats["minutes_per_segment"]["straight"] == pytest.approx(n / 25 / 60)
    vis = stats["visibility"]["left"]
    assert vis["3"] + vis["2"] + vis["fewer"] == pytest.approx(1.0)


def test_llt_simulate_writes_validated_sessions_and_summary(tmp_path, capsys):
    out = tmp_path / "run"
    argv = ["simulate", "--out", str(out), "--minutes", "0.4", "--seed", "3", "--sessions", "2"]
    assert main(argv) == 0
    printed = capsys.readouterr().out
    assert "minutes per segment" in printed and "left  foot: 3 markers" in printed
    files = sorted(out.glob("*.npz"))
    assert [f.name for f in files] == ["sim_3_000.npz", "sim_3_001.npz"]
    for f in files:
        ses.load_session(f)
    summary = json.loads((out / "summary.json").read_text())
    assert summary["sessions"] == 2 and summary["minutes"] == pytest.approx(0.4)
    assert set(summary["minutes_per_segment"]) == set(ses.SEGMENT_NAMES)
    assert sum(summary["minutes_per_segment"].values()) == pytest.approx(0.4)
    for foot in ("left", "right"):
        assert sum(summary["visibility"][foot].values()) == pytest.approx(1.0)
    assert (out / "summary.png").stat().st_size > 10_000  # the preview figure
    first = files[0].read_bytes()
    assert main(argv + ["--out", str(tmp_path / "again"), "--no-plot"]) == 0
    assert (tmp_path / "again" / "sim_3_000.npz").read_bytes() == first  # same seed, identical files
    assert not (tmp_path / "again" / "summary.png").exists()
    with zipfile.ZipFile(files[0]) as zf:
        assert all(info.date_time == (1980, 1, 1, 0, 0, 0) for info in zf.infolist())


def test_llt_simulate_rejects_bad_arguments(tmp_path, capsys):
    assert main(["simulate", "--out", str(tmp_path), "--minutes", "-1", "--seed", "0"]) == 2
    assert "--minutes" in capsys.readouterr().err


@pytest.mark.parametrize("window", [0, 28])
def test_labels_are_exactly_llt_jax_labels_of_the_stored_poses(session, window):
    """build_session pads the poses to a length bucket for compilation; the labels must not change."""
    import jax
    import jax.numpy as jnp

    from llt_jax import labels_from_trajectory

    T = session["T_world_waist"]
    got, valid = ses._labels(T, float(session["fps"]), window)
    with jax.enable_x64(True):
        want, want_valid = labels_from_trajectory(
            jnp.asarray(T.astype(np.float64)), 1.0 / float(session["fps"]), window
        )
    np.testing.assert_array_equal(got, np.asarray(want, np.float32))
    np.testing.assert_array_equal(valid, np.asarray(want_valid))
    if window == 0:
        np.testing.assert_array_equal(got, session["labels"])


def test_outputs_respect_the_umask(tmp_path, session):
    """Sessions, BVH files, JSON reports and profiles are written atomically with the mode of any new file
    (0666 less the umask), not mkstemp's 0600; a failed write leaves nothing behind."""
    import os

    import kinematics as kin
    from kinematics._atomic import atomic_write
    from training.app.profile import make_profile, save_profile

    skeleton = kin.BvhSkeleton(
        ("Hips", "Leg"), (-1, 0), np.array([[0.0, 0, 0], [0, -40.0, 0]]), (1,), np.zeros((1, 3))
    )
    for mask in (0o022, 0o077, 0o002):
        old = os.umask(mask)
        try:
            out = tmp_path / f"m{mask:o}"
            paths = [
                ses.save_session(out / "s.npz", session),
                kin.write_bvh(
                    out / "a.bvh", skeleton, np.tile(np.eye(3), (2, 2, 1, 1)), np.zeros((2, 3)), 30.0
                ),
                save_profile(
                    out / "me.json", make_profile(session["template"], None, None, {"kind": "test"})
                ),
            ]
            with atomic_write(out / "r.json") as f:
                f.write("{}")
            paths.append(out / "r.json")
        finally:
            os.umask(old)
        for p in paths:
            assert (p.stat().st_mode & 0o777) == (0o666 & ~mask), (p.name, oct(mask), oct(p.stat().st_mode))
        with pytest.raises(RuntimeError), atomic_write(out / "r.json") as f:
            f.write("half")
            raise RuntimeError("interrupted")
        assert (out / "r.json").read_text() == "{}"
        assert sorted(p.name for p in out.iterdir()) == ["a.bvh", "me.json", "r.json", "s.npz"]
