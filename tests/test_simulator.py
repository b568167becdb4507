"""The procedural walker: physical consistency, coverage of motions, determinism, and gait statistics
compared with the real walking of ../shared/data/bandai-walk/GAIT-STATS.md (measured the same way)."""

from __future__ import annotations

import numpy as np
import pytest

from llt_jax import integrate_labels
from training.data import simulated
from training.data.session import load_session, save_session
from training.sim import simulator as sim
from training.sim.commands import STRAIGHT, integrate_path, sample_commands
from training.sim.footsteps import HEEL_X, TOE_X, plan_footsteps
from training.sim.gait_stats import measure_gait
from training.sim.subject import cadence, sample_subject

FPS = 30.0  # the simulator's default rate (llt_jax.camera.CAMERA_FPS)


@pytest.fixture(scope="module")
def ten_minutes() -> sim.Motion:
    return sim.simulate_motion(np.random.default_rng(7), 10.0, FPS)


@pytest.fixture(scope="module")
def population() -> list[sim.Motion]:
    """16 subjects, 1.5 minutes each: enough strides for stable medians, ~1 s to generate."""
    return [sim.simulate_motion(np.random.default_rng(1000 + i), 1.5, FPS) for i in range(16)]


def _sole_points(motion: sim.Motion) -> np.ndarray:
    """World positions (T, 2, 2, 3) of the heel and toe-tip sole points (the rocker pivots)."""
    L, h = motion.subject["foot_length"], motion.subject["ankle_height"]
    local = np.array([[HEEL_X * L, 0.0, -h, 1.0], [TOE_X * L, 0.0, -h, 1.0]])
    return np.einsum("tfij,pj->tfpi", motion.T_world_foot, local)[..., :3]


def test_stance_feet_do_not_slip(ten_minutes):
    """In contact, the sole point on the floor (heel, toe tip, or both when flat) moves < 1 cm/s."""
    m = ten_minutes
    pts = _sole_points(m)
    both = m.contact[:-1] & m.contact[1:]  # (T-1, 2)
    speed = np.linalg.norm(np.diff(pts, axis=0), axis=-1) * FPS  # (T-1, 2, 2)
    on_floor = pts[:-1, ..., 2] < 1e-6  # which of heel / toe touches the floor
    assert on_floor[both].any(axis=-1).all(), "a foot in contact has neither heel nor toe on the floor"
    slip = np.where(on_floor, speed, np.inf).min(axis=-1)[both]
    assert slip.max() < 0.01, f"stance slip {slip.max():.4f} m/s"
    assert 0.4 < m.contact.mean() < 0.8


def test_soles_stay_above_the_floor_and_legs_fit(ten_minutes):
    m = ten_minutes
    pts = _sole_points(m)
    assert pts[..., 2].min() > -1e-6
    # Mid-swing (2+ frames from any contact) the lowest sole point clears the floor.
    near = m.contact | np.roll(m.contact, 1, 0) | np.roll(m.contact, -1, 0)
    near |= np.roll(m.contact, 2, 0) | np.roll(m.contact, -2, 0)
    assert np.percentile(pts[..., 2].min(axis=-1)[~near], 1) > 0.005
    legs = m.legs_world
    thigh = np.linalg.norm(legs[:, :, 1] - legs[:, :, 0], axis=-1)
    np.testing.assert_allclose(thigh, m.subject["thigh_length"], atol=1e-6)
    reach = np.linalg.norm(legs[:, :, 2] - legs[:, :, 0], axis=-1) / m.subject["leg_length"]
    assert reach.max() < 1.01  # the pelvis stays within reach of both ankles
    # The feet keep up with the body (no foot left behind when the trunk outpaces the steps).
    ahead = m.T_world_foot[:, :, :2, 3] - m.T_world_waist[:, None, :2, 3]
    assert np.linalg.norm(ahead, axis=-1).max() < 0.75 * m.subject["leg_length"]
    np.testing.assert_allclose(legs[:, :, 2], m.T_world_foot[:, :, :3, 3])
    for R in (m.T_world_waist[:, :3, :3], m.T_world_foot[:, :, :3, :3]):
        RtR = np.swapaxes(R, -1, -2) @ R
        np.testing.assert_allclose(RtR, np.broadcast_to(np.eye(3), RtR.shape), atol=1e-9)
        np.testing.assert_allclose(np.linalg.det(R), 1.0, atol=1e-9)


def test_every_segment_class_in_ten_minutes(ten_minutes):
    seg = ten_minutes.segment
    minutes = np.bincount(seg, minlength=5) / FPS / 60.0
    assert seg.dtype == np.int8 and seg.shape == (int(10 * 60 * FPS),)
    assert (minutes > 0.1).all(), f"minutes per class {minutes}"
    assert minutes[STRAIGHT] == minutes.max()  # long straight stretches dominate


def test_commands_cover_what_people_do():
    rng = np.random.default_rng(3)
    subject = sample_subject(rng)
    cmd = sample_commands(rng, int(20 * 60 * FPS), FPS, subject)
    speed = np.hypot(cmd.v_fwd, cmd.v_lat)
    assert cmd.v_fwd.max() > 1.6 and np.any((cmd.v_fwd > 0.3) & (cmd.v_fwd < 0.5))
    assert np.abs(cmd.omega).max() > np.deg2rad(75)
    assert np.any((np.abs(cmd.omega) > 0.6) & (speed < 0.1)), "no turning on the spot"
    assert np.any(cmd.v_fwd < -0.15), "no backward steps"
    assert np.any(np.abs(cmd.v_lat) > 0.15), "no side steps"
    assert np.mean(speed < 0.05) > 0.03, "no standing"
    # Smooth: accelerations of a person, not jumps.
    assert np.abs(np.diff(cmd.v_fwd)).max() * FPS < 3.0
    assert np.abs(np.diff(cmd.omega)).max() * FPS < np.deg2rad(400)
    # Dwell: the activity changes every few seconds, not every frame.
    changes = np.count_nonzero(np.diff(cmd.activity))
    assert 20 * 60 / 15 < changes < 20 * 60 / 2


def test_sharp_turns_and_cadence_follow_speed():
    subject = sample_subject(np.random.default_rng(0))
    v = np.array([0.3, 0.8, 1.2, 1.8])
    f = cadence(v, subject)
    assert np.all(np.diff(f) > 0) and f.min() >= 1.4 and f.max() <= 2.4


def test_footsteps_alternate_and_follow_the_path(ten_minutes):
    rng = np.random.default_rng(11)
    subject = sample_subject(rng)
    n = int(3 * 60 * FPS)
    cmd = sample_commands(rng, n, FPS, subject)
    path, psi = integrate_path(cmd, FPS)
    steps, periods = plan_footsteps(path, psi, cmd, FPS, subject)
    real = np.isfinite(steps.t_on)
    on, foot = steps.t_on[real], steps.foot[real]
    assert np.all(np.diff(on) > 0)
    continuous = np.diff(on) < 0.9  # within a bout of walking
    assert np.all(foot[1:][continuous] != foot[:-1][continuous])
    assert np.all(steps.t_on[real] > steps.t_off[real])
    assert 0.25 < np.median(periods) < 0.75


def test_same_seed_same_motion_different_seed_different():
    a = sim.simulate_motion(np.random.default_rng(5), 0.5)
    b = sim.simulate_motion(np.random.default_rng(5), 0.5)
    c = sim.simulate_motion(np.random.default_rng(6), 0.5)
    for x, y in zip(a[:4], b[:4], strict=True):
        np.testing.assert_array_equal(x, y)
    assert a.subject == b.subject and a.subject != c.subject
    assert not np.allclose(a.T_world_waist[-1], c.T_world_waist[-1])


def test_sessions_same_seed_identical_files(tmp_path):
    a = simulated.simulate_sessions(0.4, seed=21, sessions=2)
    b = simulated.simulate_sessions(0.4, seed=21, sessions=2)
    c = simulated.simulate_sessions(0.4, seed=22, sessions=2)
    assert len(a) == 2
    for key in a[0]:
        np.testing.assert_array_equal(a[0][key], b[0][key], err_msg=key)
    assert not np.array_equal(a[0]["markers"], a[1]["markers"])  # sessions differ from each other
    assert not np.array_equal(a[0]["T_world_waist"], c[0]["T_world_waist"])
    assert a[0]["subject"] != a[1]["subject"]
    pa = save_session(tmp_path / "a.npz", a[0])
    pb = save_session(tmp_path / "b.npz", b[0])
    assert pa.read_bytes() == pb.read_bytes()
    loaded = load_session(pa)
    assert loaded["markers"].shape == (int(0.2 * 60 * FPS), 2, 3, 3)


def test_labels_integrate_back_over_a_minute():
    """DESIGN.md "Labels": integrating the stored labels reproduces the stored waist path (< 1 mm)."""
    (s,) = simulated.simulate_sessions(1.0, seed=4)
    dt = 1.0 / float(s["fps"])
    T = s["T_world_waist"].astype(np.float64)
    yaw0 = np.arctan2(T[0, 1, 0], T[0, 0, 0])
    labels = s["labels"].astype(np.float64)[:-1]
    p, yaw = integrate_labels(labels, dt, p0=T[0, :2, 3], yaw0=yaw0)
    err = np.linalg.norm(np.asarray(p) - T[:, :2, 3], axis=-1)
    assert err.max() < 1e-3, f"position error {err.max() * 1000:.3f} mm"
    heading = np.arctan2(T[:, 1, 0], T[:, 0, 0])
    assert np.abs(np.angle(np.exp(1j * (np.asarray(yaw) - heading)))).max() < 1e-5
    assert not s["label_valid"][-1] and s["label_valid"][:-1].all()
    path_length = np.sum(np.linalg.norm(np.diff(T[:, :2, 3], axis=0), axis=-1))
    assert path_length > 20.0  # a real walk, not a stand


# Real walking, GAIT-STATS.md ("walk all", median [5 %, 95 %]): (median, tolerance on our median).
# Our value is the median over 16 simulated subjects of each subject's median.
GAIT_REFERENCE = {
    "speed": (1.27, 0.15),
    "cadence": (1.84, 0.15),
    "step_length": (0.68, 0.08),
    "step_width": (0.086, 0.035),
    "stance_fraction": (0.58, 0.05),
    "double_support": (0.17, 0.07),
    "toe_peak": (0.148 - 0.042, 0.03),  # above the flat-foot toe height
    "ankle_peak": (0.259 - 0.117, 0.035),  # above the flat-foot ankle height
    "pitch_hs": (18.0, 6.0),
    "pitch_to": (-40.0, 6.0),
    "pitch_range": (68.0, 10.0),
    "toe_out_left": (8.0, 5.0),
    "toe_out_right": (13.0, 5.0),
    "bob": (0.059, 0.02),
    "sway": (0.059, 0.02),
    "yaw_sway": (17.5, 5.0),
}


def test_gait_statistics_match_real_walking(population):
    stats = [measure_gait(m) for m in population]
    assert all(s["strides"] >= 10 for s in stats)
    report = {}
    for key, (real, tol) in GAIT_REFERENCE.items():
        ours = float(np.median([s[key][0] for s in stats if s[key] is not None]))
        report[key] = ours
        assert abs(ours - real) <= tol, f"{key}: simulated {ours:.3f}, real {real} +- {tol}"
    # Cadence stays in the human range on every steady stride.
    assert min(s["cadence"][1] for s in stats) > 1.3 and max(s["cadence"][2] for s in stats) < 2.45
    # The right foot points more outward than the left (GAIT-STATS section 2).
    assert report["toe_out_right"] > report["toe_out_left"]


def test_pelvis_heading_sway_and_feet_relative_to_pelvis(population):
    stats = [measure_gait(m) for m in population]
    raw_p95 = np.median([s["raw_turn_rate_straight"][2] for s in stats])
    smooth_p95 = np.median([s["yaw_rate_straight"][2] for s in stats])
    assert 35.0 < raw_p95 < 100.0  # real: 69 deg/s (the stride's yaw sway in the raw rate)
    assert smooth_p95 < 15.0  # real: 10.7 deg/s after the 1 s box average
    for foot, sign in (("left", 1.0), ("right", -1.0)):
        x = np.median([s["ankle_from_pelvis"][foot]["x"][0] for s in stats])
        y = np.median([s["ankle_from_pelvis"][foot]["y"][0] for s in stats])
        z = np.median([s["ankle_from_pelvis"][foot]["z"][0] for s in stats])
        x_lo = np.median([s["ankle_from_pelvis"][foot]["x"][1] for s in stats])
        x_hi = np.median([s["ankle_from_pelvis"][foot]["x"][2] for s in stats])
        assert abs(x - -0.08) < 0.04 and abs(sign * y - 0.065) < 0.03 and abs(z - -0.76) < 0.04
        assert abs(x_lo - -0.36) < 0.08 and abs(x_hi - 0.29) < 0.08  # the feet's fore-aft range


def test_sharp_turns_match_real_turn_profiles(ten_minutes, population):
    turns = [measure_gait(m)["sharp_turns"] for m in [ten_minutes, *population]]
    turns = [t for t in turns if t["count"]]
    peak = np.median([t["peak_rate"][0] for t in turns])
    above = np.median([t["time_above_15"][0] for t in turns])
    angle = np.median([t["angle_abs"][0] for t in turns])
    assert 55.0 < peak < 90.0  # real: 67 (left) / 72 (right) deg/s
    assert 1.5 < above < 2.6  # real: 1.93 / 1.97 s above 15 deg/s
    assert 80.0 < angle < 115.0  # real: main turn 85 / 88 deg, clip total 92 / 94 deg


def test_reference_numbers_are_those_of_gait_stats(shared_data):
    """GAIT_REFERENCE above copies GAIT-STATS.md; check the copy against the file itself."""
    text = (shared_data / "bandai-walk" / "GAIT-STATS.md").read_text()

    def medians(row_label: str, occurrence: int) -> list[float]:
        rows = [line for line in text.splitlines() if line.startswith(f"| {row_label} |")]
        cells = rows[occurrence].strip("|").split("|")[1:]
        return [float(c.split("[")[0]) for c in cells if "[" in c]

    gait = medians("**walk all**", 0)  # speed, cadence, step length, width, stance, double support, ...
    swing = medians("**walk all**", 1)  # toe peak, ankle peak, mid-swing toe, pitch HS, TO, range, toe-out
    pelvis = medians("**all**", 0)  # bob, sway, yaw sway, ...
    expected = {
        "speed": gait[0],
        "cadence": gait[1],
        "step_length": gait[2],
        "step_width": gait[3],
        "stance_fraction": gait[4],
        "double_support": gait[5],
        "pitch_hs": swing[3],
        "pitch_to": swing[4],
        "pitch_range": swing[5],
        "toe_out_left": swing[6],
        "toe_out_right": swing[7],
        "bob": pelvis[0],
        "sway": pelvis[1],
        "yaw_sway": pelvis[2],
    }
    for key, value in expected.items():
        assert GAIT_REFERENCE[key][0] == pytest.approx(value), key
    assert GAIT_REFERENCE["toe_peak"][0] == pytest.approx(swing[0] - 0.042)
    assert GAIT_REFERENCE["ankle_peak"][0] == pytest.approx(swing[1] - 0.117)
