"""Who walks: a sampled person's body dimensions and gait style, and the cadence that goes with a speed.

`sample_subject(rng) -> dict` (lengths in m, angles in degrees; stored as the session's `subject`) and
`cadence(speed, subject)` (steps per second). Ranges follow adult anthropometry and
../shared/data/bandai-walk/GAIT-STATS.md. Batching: numpy; `cadence` broadcasts over speeds.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np


def sample_subject(rng: np.random.Generator) -> dict[str, Any]:
    """Body dimensions and gait style of one person (lengths in m, angles in degrees).

    Ranges follow adult anthropometry and ../shared/data/bandai-walk/GAIT-STATS.md (walk, all styles):
    cadence at 1.2 m/s about 1.65-2.1 steps/s, step width 0.03-0.17 m, toe-out -5..20 degrees with the
    right foot 3-11 degrees more outward, pelvis bob 3-10 cm, lateral sway 4-9 cm and yaw sway 8-27
    degrees peak to peak per stride, foot pitch +18 degrees at heel strike and -40 at toe off.
    """
    height = float(rng.uniform(1.55, 1.92))
    leg = 0.475 * height * float(rng.uniform(0.97, 1.03))  # hip joint to ankle joint
    thigh_fraction = float(rng.uniform(0.51, 0.55))
    foot_length = 0.152 * height * float(rng.uniform(0.96, 1.04)) + 0.015  # shoe length
    toe_out_left = float(np.clip(rng.normal(6.0, 6.0), -14.0, 16.0))
    leg_scale = math.sqrt(0.80 / leg)
    return {
        "body_height": round(height, 4),
        "leg_length": round(leg, 4),
        "thigh_length": round(leg * thigh_fraction, 4),
        "shank_length": round(leg * (1.0 - thigh_fraction), 4),
        "hip_width": round(float(rng.uniform(0.16, 0.22)) * height / 1.72, 4),  # between hip joints
        "hip_drop": round(float(rng.uniform(0.05, 0.07)), 4),  # pelvis origin above the hip joints
        "foot_length": round(foot_length, 4),
        "ankle_height": round(float(rng.uniform(0.085, 0.11)), 4),  # shod ankle joint above the floor
        "shoe_size_eu": round(1.5 * ((foot_length - 0.015) * 100.0 + 1.5) * 2.0) / 2.0,
        "preferred_speed": round(float(np.clip(rng.normal(1.25, 0.12), 0.95, 1.55)), 3),
        "cadence_ref": round(float(np.clip(rng.normal(1.83, 0.11), 1.6, 2.15)) * leg_scale, 4),
        "step_width": round(float(np.clip(0.09 * math.exp(rng.normal(0.0, 0.3)), 0.03, 0.17)), 4),
        "toe_out_left_deg": round(toe_out_left, 2),
        "toe_out_right_deg": round(toe_out_left + float(rng.uniform(3.0, 11.0)), 2),
        "bob": round(float(np.clip(rng.lognormal(math.log(0.07), 0.3), 0.035, 0.13)), 4),
        "sway": round(float(np.clip(rng.lognormal(math.log(0.062), 0.25), 0.035, 0.1)), 4),
        "yaw_sway_deg": round(float(np.clip(rng.normal(16.5, 5.0), 6.0, 30.0)), 2),
        "pelvis_roll_deg": round(float(rng.uniform(6.0, 12.0)), 2),
        "pelvis_pitch_deg": round(float(rng.uniform(4.0, 9.0)), 2),
        "pitch_heel_strike_deg": round(float(np.clip(rng.normal(21.0, 7.0), 4.0, 32.0)), 2),
        "pitch_toe_off_deg": round(float(np.clip(rng.normal(-45.0, 5.0), -56.0, -34.0)), 2),
        "stance_fraction": round(float(rng.uniform(0.54, 0.60)), 4),
        "ankle_behind_pelvis": round(float(rng.uniform(0.07, 0.12)), 4),
    }


def cadence(speed: np.ndarray | float, subject: dict[str, Any]) -> np.ndarray:
    """Steps per second for a walking speed (m/s): cadence_ref * (v / 1.2)**0.3, clipped to 1.4-2.4."""
    v = np.maximum(np.abs(np.asarray(speed, float)), 1e-3)
    return np.clip(subject["cadence_ref"] * (v / 1.2) ** 0.3, 1.4, 2.4)
