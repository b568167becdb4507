"""The body above the feet: the pelvis trajectory (bob, sway, yaw sway, roll, pitch) and the leg joints.

`pelvis_trajectory` gives `T_world_waist` from the trunk path and the planned steps, kept within reach
of the legs; `leg_joints` places hip, knee and ankle of each leg (knees by two-link IK) for the camera's
leg occlusion. Batching: numpy over frames; float64.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from kinematics.geometry_np import make_transform, rpy_matrix
from training.sim.commands import smooth
from training.sim.footsteps import Footsteps


def pelvis_trajectory(
    path_xy: np.ndarray,
    psi: np.ndarray,
    steps: Footsteps,
    feet: np.ndarray,
    fps: float,
    subject: dict[str, Any],
    rng: np.random.Generator,
) -> np.ndarray:
    """T_world_waist (T, 4, 4): the path plus the stride's bob, lateral sway, yaw sway, roll and pitch.

    The oscillations are locked to the heel strikes (one bob and one pitch cycle per step, one sway, yaw
    and roll cycle per stride) and scale with step length; the pelvis is kept low enough for both legs
    to reach their ankles.
    """
    n = path_xy.shape[0]
    t = np.arange(n) / fps
    real = np.isfinite(steps.t_on)
    on = steps.t_on[real]
    foot = steps.foot[real]
    # Step length of each step (distance between consecutive opposite footholds), for the amplitudes.
    xs, ys = steps.x[real], steps.y[real]
    if len(on) >= 2:
        dist = np.hypot(np.diff(xs), np.diff(ys))
        amp = np.clip(np.append(dist[:1], dist) / 0.65, 0.0, 1.3) ** 1.0
    else:
        amp = np.zeros(len(on))
    # Frame -> step interval k (from heel strike k to k + 1); outside walking the amplitude is zero.
    k = np.searchsorted(on, t, side="right") - 1
    valid = (k >= 0) & (k < len(on) - 1)
    kc = np.clip(k, 0, max(len(on) - 2, 0))
    if len(on) >= 2:
        t0, t1 = on[kc], on[kc + 1]
        gap = t1 - t0
        frac = np.clip((t - t0) / np.maximum(gap, 1e-6), 0.0, 1.0)
        valid &= gap < 1.2  # a pause: no stride oscillation
        a = np.where(valid, amp[kc] + (amp[kc + 1] - amp[kc]) * frac, 0.0)
        sgn = np.where(foot[kc] == 0, 1.0, -1.0)
    else:
        frac = np.zeros(n)
        a = np.zeros(n)
        sgn = np.ones(n)
    a = smooth(a, 5)
    bob = subject["bob"] * a * 0.5 * (1.0 + np.cos(2.0 * np.pi * frac))  # 1 at heel strike, 0 at mid-stance
    sway = 0.5 * subject["sway"] * a * sgn * np.sin(np.pi * frac)
    yaw_sway = -0.5 * np.deg2rad(subject["yaw_sway_deg"]) * a * sgn * np.cos(np.pi * frac)
    roll = 0.5 * np.deg2rad(subject["pelvis_roll_deg"]) * a * sgn * np.sin(np.pi * frac)
    pitch = 0.5 * np.deg2rad(subject["pelvis_pitch_deg"]) * a * np.cos(2.0 * np.pi * frac)
    # Postural sway while standing and walking: a few millimetres and a degree, slowly.
    wobble = np.stack([smooth(rng.normal(0.0, 1.0, n), int(2.0 * fps)) for _ in range(3)]) * math.sqrt(
        2.0 * fps
    )
    yaw = psi + yaw_sway + np.deg2rad(0.6) * wobble[2]
    c, s = np.cos(psi), np.sin(psi)
    x = path_xy[:, 0] - s * sway + 0.003 * wobble[0]
    y = path_xy[:, 1] + c * sway + 0.003 * wobble[1]

    leg = subject["leg_length"]
    z_nominal = subject["ankle_height"] + subject["hip_drop"] + 0.985 * leg - bob
    # Reach: both hips must stay within 0.995 leg lengths of their ankles (the pelvis drops instead).
    R = rpy_matrix(yaw, pitch, roll)
    z = z_nominal.copy()
    for side in (1.0, -1.0):
        hip_off = R @ np.array([0.0, side * 0.5 * subject["hip_width"], -subject["hip_drop"]])
        ankle = feet[:, 0 if side > 0 else 1, :3, 3]
        dxy2 = (x + hip_off[:, 0] - ankle[:, 0]) ** 2 + (y + hip_off[:, 1] - ankle[:, 1]) ** 2
        reach = np.sqrt(np.maximum((0.995 * leg) ** 2 - dxy2, 0.0))
        z = np.minimum(z, ankle[:, 2] + reach - hip_off[:, 2])
    z = np.minimum(smooth(z, 3), z_nominal)
    return make_transform(R, np.stack([x, y, z], axis=-1))


def leg_joints(T_world_waist: np.ndarray, T_world_foot: np.ndarray, subject: dict[str, Any]) -> np.ndarray:
    """legs_world (T, 2, 3, 3): hip, knee, ankle per leg; knees by two-link IK, bending toward the toes."""
    a, b = subject["thigh_length"], subject["shank_length"]
    out = np.zeros(T_world_foot.shape[:2] + (3, 3))
    for f, side in ((0, 1.0), (1, -1.0)):
        hip = T_world_waist[:, :3, 3] + T_world_waist[:, :3, :3] @ np.array(
            [0.0, side * 0.5 * subject["hip_width"], -subject["hip_drop"]]
        )
        ankle = T_world_foot[:, f, :3, 3]
        d_vec = ankle - hip
        d = np.linalg.norm(d_vec, axis=-1)
        u = d_vec / np.maximum(d, 1e-9)[:, None]
        hint = T_world_foot[:, f, :3, 0] * np.array([1.0, 1.0, 0.0]) + 0.3 * T_world_waist[:, :3, 0]
        w = hint - np.sum(hint * u, -1, keepdims=True) * u
        w /= np.maximum(np.linalg.norm(w, axis=-1, keepdims=True), 1e-9)
        dc = np.clip(d, abs(a - b) + 1e-4, a + b - 1e-6)
        cos_hip = np.clip((a * a + dc * dc - b * b) / (2.0 * a * dc), -1.0, 1.0)
        knee = hip + a * (cos_hip[:, None] * u + np.sqrt(1.0 - cos_hip**2)[:, None] * w)
        out[:, f, 0], out[:, f, 1], out[:, f, 2] = hip, knee, ankle
    return out
