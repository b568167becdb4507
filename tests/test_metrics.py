"""The evaluation figures (DESIGN.md "Evaluation") on cases with known answers."""

from __future__ import annotations

import numpy as np
import pytest

import llt_jax
from llt_jax._metrics import class_metrics, combine_trajectories, trajectory_metrics
from llt_jax._trajectory import integrate_labels_np as integrate

FPS = 25.0


def _straight(frames: int, speed: float = 1.0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    labels = np.zeros((frames, 3))
    labels[:, 0] = speed
    return labels, np.ones(frames, bool), np.full(frames, 1 / FPS)


def test_perfect_prediction_scores_perfectly():
    labels, valid, dt = _straight(300)
    labels[100:200, 2] = 0.5 / FPS  # a left turn at 0.5 rad/s
    segment = np.where(np.arange(300) // 100 == 1, 2, 1)
    m = class_metrics(labels, labels, valid, segment, dt)
    assert m["straight"]["frames"] == 200 and m["left"]["frames"] == 100 and m["right"]["frames"] == 0
    assert m["left"]["speed_mae_mps"] == 0 and m["left"]["linear_in_tolerance"] == 1.0
    assert m["left"]["angular_in_tolerance"] == 1.0 and m["left"]["angular_frames"] == 100
    assert m["straight"]["angular_frames"] == 0 and np.isnan(m["straight"]["angular_in_tolerance"])
    assert np.isnan(m["right"]["speed_mae_mps"])
    t = trajectory_metrics(labels, labels, dt)
    assert t["ate_m"] < 1e-12 and t["drift_pct"] < 1e-10 and t["rte_10s_m"] < 1e-12


@pytest.mark.parametrize(("factor", "inside"), [(1.10, 1.0), (1.17, 0.0), (0.80, 1.0), (0.79, 0.0)])
def test_linear_tolerance_band_edges(factor, inside):
    labels, valid, dt = _straight(100)
    labels[:20, 0] = 0.05  # standing-ish frames: below 0.1 m/s, not counted for the relative error
    pred = labels * np.array([factor, 1.0, 1.0])
    m = class_metrics(pred, labels, valid, np.ones(100, int), dt)["straight"]
    assert m["linear_frames"] == 80 and m["linear_in_tolerance"] == inside
    np.testing.assert_allclose(m["speed_mae_mps"], abs(factor - 1) * (0.8 * 1.0 + 0.2 * 0.05))


@pytest.mark.parametrize(
    ("factor", "inside"), [(1.24, 1.0), (1.26, 0.0), (0.68, 1.0), (0.66, 0.0), (-1.0, 0.0)]
)
def test_angular_tolerance_band_edges(factor, inside):
    labels, valid, dt = _straight(50)
    labels[:, 2] = -0.8 / FPS  # right turn at 0.8 rad/s: relative errors are signed against the truth
    pred = labels * np.array([1.0, 1.0, factor])
    m = class_metrics(pred, labels, valid, np.full(50, 3), dt)["right"]
    assert m["angular_frames"] == 50 and m["angular_in_tolerance"] == inside
    np.testing.assert_allclose(m["angular_mae_radps"], abs(factor - 1) * 0.8)


def test_invalid_frames_are_not_counted():
    labels, valid, dt = _straight(10)
    valid[-3:] = False
    pred = labels.copy()
    pred[-3:, 0] = 100.0
    m = class_metrics(pred, labels, valid, np.ones(10, int), dt)["straight"]
    assert m["frames"] == 7 and m["speed_mae_mps"] == 0.0


def test_trajectory_of_a_constant_speed_bias():
    labels, _, dt = _straight(501)  # 20 s at 1 m/s to the last frame (whose own label is never used)
    pred = labels * np.array([1.05, 1.0, 1.0])
    t = trajectory_metrics(pred, labels, dt)
    np.testing.assert_allclose(t["distance_m"], 20.0)
    np.testing.assert_allclose(t["end_error_m"], 1.0)
    np.testing.assert_allclose(t["drift_pct"], 5.0)
    elapsed = np.arange(501) / FPS
    np.testing.assert_allclose(t["ate_m"], np.sqrt(np.mean((0.05 * elapsed) ** 2)))
    np.testing.assert_allclose(t["rte_10s_m"], 0.5, rtol=1e-6)  # 10 s x 0.05 m/s, every window
    both = combine_trajectories([t, trajectory_metrics(labels, labels, dt)])
    np.testing.assert_allclose(both["drift_pct"], 2.5)  # 1 m over 40 m


def test_integrate_matches_the_library_integration():
    rng = np.random.default_rng(0)
    labels = rng.normal(size=(40, 3)) * np.array([1.0, 0.2, 0.05])
    dt = np.full(40, 1 / FPS)
    p, yaw = integrate(labels, dt)
    p_ref, yaw_ref = llt_jax.integrate_labels(labels, dt)
    np.testing.assert_allclose(p, np.asarray(p_ref), atol=1e-12)
    np.testing.assert_allclose(yaw, np.asarray(yaw_ref), atol=1e-12)


# --- the avatar's feet ------------------------------------------------------------------------------------

ANKLE = 0.09  # the ankle's height over a flat foot (m)


def _walking_feet(fps: float = 30.0, steps: int = 6, stance_s: float = 0.5, swing_s: float = 0.4):
    """True feet (T, 2, 4, 4) that take turns: a stance (still, at ankle height) then a swing (0.6 m forward,
    raised up to 10 cm, landing on its last frame), the right foot starting its first swing half a cycle
    after the left; the runs of still frames (foot, first, last) and dt (T,)."""
    n_stance, n_swing = round(stance_s * fps), round(swing_s * fps)
    cycle = n_stance + n_swing
    T = steps * cycle
    p = np.zeros((T, 2, 3))
    p[..., 2] = ANKLE
    p[:, 1, 1] = 0.1
    runs = []
    for f in range(2):
        lift = n_stance + f * (cycle // 2)  # the first swing frame
        x, first = 0.0, 0
        for i in range(T):
            phase = (i - lift) % cycle
            if i >= lift and phase < n_swing:  # swing
                u = (phase + 1) / n_swing
                p[i, f, 0] = x + 0.6 * u
                p[i, f, 2] = ANKLE + 0.1 * np.sin(np.pi * u)
                if phase == 0:
                    runs.append((f, first, i - 1))
                if phase == n_swing - 1:
                    x, first = x + 0.6, i  # landed: still from here on
            else:
                p[i, f, 0] = x
        runs.append((f, first, T - 1))
    T_world_foot = np.broadcast_to(np.eye(4), (T, 2, 4, 4)).copy()
    T_world_foot[..., :3, 3] = p
    return T_world_foot, sorted(runs), np.full(T, 1.0 / fps)


def _other_world(T: np.ndarray, yaw: float = 1.0, shift=(3.0, -2.0)) -> np.ndarray:
    """The same poses in a world turned by `yaw` about z and shifted in x, y (z shared)."""
    A = np.eye(4)
    A[:2, :2] = [[np.cos(yaw), -np.sin(yaw)], [np.sin(yaw), np.cos(yaw)]]
    A[:2, 3] = shift
    return A @ T


def test_true_stances_are_the_still_low_runs():
    from llt_jax._metrics import MIN_STANCE_S, true_stances

    T, runs, dt = _walking_feet()
    found = true_stances(T, dt)
    # a still run's first frame is the landing, whose step in is fast; its last frame's step out is fast
    # (but the session's last frame has no step out)
    expected = [(f, a + (a > 0), b - (b < len(dt) - 1)) for f, a, b in runs]
    assert (
        found == [(f, a, b) for f, a, b in expected if (b - a) * dt[0] >= MIN_STANCE_S] and len(found) >= 10
    )
    # a still run shorter than MIN_STANCE_S does not count, nor does a still foot held high
    short = T.copy()
    n = int(MIN_STANCE_S * 30) - 1  # frames a little shorter than the minimum
    short[:, 0, 0, 3] = np.where(np.arange(len(dt)) % (n + 2) < n, 0.0, np.arange(len(dt)) * 0.1)
    assert not [s for s in true_stances(short, dt) if s[0] == 0]
    high = T.copy()
    high[:, 1, 2, 3] += np.where(np.arange(len(dt)) < len(dt) // 2, 0.0, 0.05)  # standing on a 5 cm step
    assert len([s for s in true_stances(high, dt) if s[0] == 1]) < len([s for s in found if s[0] == 1])


def test_avatar_metrics_of_a_known_slide_in_another_world():
    from llt_jax._metrics import avatar_metrics, true_stances

    T, _, dt = _walking_feet()
    stances = true_stances(T, dt)
    perfect = avatar_metrics(T, _other_world(T), dt)
    assert perfect["stances"] == len(stances) > 8
    assert perfect["foot_skate_cm"] < 1e-9 and perfect["foot_height_error_cm"] < 1e-9
    assert perfect["foot_skate_true_cm"] < 1e-9 and perfect["foot_height_error_all_cm"] < 1e-9
    # the avatar's planted feet slide forward at 5 cm/s, and their ankles are 1 cm too high, everywhere
    avatar = T.copy()
    still = np.zeros(dt.shape + (2,), bool)
    for f, a, b in stances:
        still[a : b + 1, f] = True
    slide = np.cumsum(np.where(still, 0.05 / 30.0, 0.0), axis=0)  # metres, accumulated over stance frames
    avatar[..., 0, 3] += slide
    avatar[..., 2, 3] += 0.01
    m = avatar_metrics(T, _other_world(avatar), dt)
    lengths = np.array([b - a for _, a, b in stances]) / 30.0  # seconds from first to last frame
    # path = displacement here (a straight slide): 5 cm/s times each stance's duration (the first frame's
    # own step happens before the stance starts)
    np.testing.assert_allclose(m["foot_skate_cm"], 5.0 * lengths.mean(), rtol=1e-9)
    np.testing.assert_allclose(m["foot_skate_displacement_cm"], m["foot_skate_cm"], rtol=1e-9)
    np.testing.assert_allclose(m["foot_height_error_cm"], 1.0, rtol=1e-9)
    np.testing.assert_allclose(m["foot_height_error_all_cm"], 1.0, rtol=1e-9)
    # a foot that slides forth and back has slid: path length 4 x 1 cm, displacement 0
    jitter = T.copy()
    for f, a, b in stances:
        k = np.arange(b - a + 1)
        jitter[a : b + 1, f, 1, 3] += 0.01 * (k % 2) * (k < 5)  # 1 cm left and back, twice
    j = avatar_metrics(T, jitter, dt)
    np.testing.assert_allclose(j["foot_skate_cm"], 4.0, rtol=1e-9)
    assert j["foot_skate_displacement_cm"] < 1e-9


def test_avatar_figures_pool_over_stances():
    from llt_jax._metrics import avatar_metrics, combine_avatar

    T, _, dt = _walking_feet()
    a = avatar_metrics(T, T, dt)
    moved = T.copy()
    moved[..., 2, 3] += 0.02
    b = avatar_metrics(T[:60], moved[:60], dt[:60])
    both = combine_avatar([a, b])
    assert both["stances"] == a["stances"] + b["stances"]
    np.testing.assert_allclose(
        both["foot_height_error_cm"], 2.0 * b["stance_frames"] / (a["stance_frames"] + b["stance_frames"])
    )
    assert combine_avatar([a])["foot_skate_cm"] == 0.0
    none = avatar_metrics(T[:2], T[:2], dt[:2])  # too short for a stance: NaN means, zero counts
    assert none["stances"] == 0 and np.isnan(none["foot_skate_cm"])
    assert combine_avatar([a, none])["foot_skate_cm"] == 0.0
    with pytest.raises(ValueError, match="must have one shape"):
        avatar_metrics(T, T[:, :1], dt)
