"""The evaluation figures (DESIGN.md "Evaluation") on cases with known answers."""

from __future__ import annotations

import numpy as np
import pytest

import llt_jax
from llt_jax._metrics import class_metrics, combine_trajectories, integrate, trajectory_metrics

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
