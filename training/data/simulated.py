"""Simulated sessions: the procedural walker (`training.sim`) seen by a sampled camera rig and shoe template.

The simulator's twin of the BVH import (`training.data.bvh`): both turn a `Motion` into a session through
`training.data.session.build_session`. The motion and the camera draw from separate child streams of the
seed, so changing the camera's noise model leaves the walk unchanged.

Public API: `simulate_session(seed, minutes, fps=30.0, smoothing_window=0, noise=None, source_extra=None,
plan=None) -> dict`, `simulate_sessions(minutes, seed, fps=30.0, sessions=1, smoothing_window=0,
noise=None) -> list[dict]` and `iter_sessions(...)` (the same, one session at a time).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterator
from typing import Any

import numpy as np

from llt_jax.camera import CAMERA_FPS
from llt_jax.markers import shoe_template
from training.data.session import build_session, with_standing_start
from training.sim.imu import ImuConfig
from training.sim.observe import ObservationNoise, sample_rig
from training.sim.simulator import SIMULATOR_VERSION, simulate_motion


def simulate_session(
    seed: int | np.random.SeedSequence,
    minutes: float,
    fps: float = CAMERA_FPS,
    smoothing_window: int = 0,
    noise: Any = None,
    source_extra: dict[str, Any] | None = None,
    plan=None,
    imu: bool = True,
    standing_start: float = 0.0,
) -> dict[str, np.ndarray]:
    """One validated session dict (format 2): a sampled subject, shoe template and camera rig, and (with
    `imu`) a simulated D435i IMU (`training.sim.imu`, its defaults). `standing_start` seconds of the first
    pose held before the motion (`training.data.session.with_standing_start`).

    The motion and the camera draw from separate child streams of `seed`, so changing the camera's
    noise model leaves the walk unchanged. `noise` is a `training.sim.observe.ObservationNoise` (default).
    """
    ss = seed if isinstance(seed, np.random.SeedSequence) else np.random.SeedSequence(int(seed))
    motion_ss, camera_ss = ss.spawn(2)
    motion = simulate_motion(np.random.default_rng(motion_ss), minutes, fps, plan=plan)
    rng = np.random.default_rng(camera_ss)
    template = shoe_template(motion.subject["foot_length"], motion.subject["ankle_height"], rng)
    rig = sample_rig(rng)
    noise = ObservationNoise() if noise is None else noise
    source = {
        "generator": "training.sim.simulator",
        "simulator_version": SIMULATOR_VERSION,
        "entropy": str(ss.entropy),
        "spawn_key": list(ss.spawn_key),
        "minutes": float(minutes),
        "fps": float(fps),
        "noise": dataclasses.asdict(noise),
        **({"plan": [list(p) for p in plan]} if plan is not None else {}),
        **(source_extra or {}),
    }
    rest_until = None
    if standing_start > 0:
        motion, rest_until = with_standing_start(motion, standing_start)
    return build_session(
        motion,
        rig,
        template,
        rng,
        smoothing_window=smoothing_window,
        source=source,
        noise=noise,
        imu=ImuConfig() if imu else None,
        rest_until=rest_until,
    )


def iter_sessions(
    minutes: float,
    seed: int,
    fps: float = CAMERA_FPS,
    sessions: int = 1,
    smoothing_window: int = 0,
    noise: Any = None,
    imu: bool = True,
    standing_start: float = 0.0,
) -> Iterator[dict[str, np.ndarray]]:
    """`sessions` sessions totalling `minutes`, one at a time; session i uses child i of `seed`."""
    if sessions < 1:
        raise ValueError(f"sessions must be >= 1, got {sessions}")
    if minutes <= 0:
        raise ValueError(f"minutes must be positive, got {minutes}")
    children = np.random.SeedSequence(int(seed)).spawn(sessions)
    for i, child in enumerate(children):
        extra = {"seed": int(seed), "session_index": i, "sessions": sessions}
        yield simulate_session(
            child,
            minutes / sessions,
            fps,
            smoothing_window,
            noise,
            extra,
            imu=imu,
            standing_start=standing_start,
        )


def simulate_sessions(
    minutes: float,
    seed: int,
    fps: float = CAMERA_FPS,
    sessions: int = 1,
    smoothing_window: int = 0,
    noise: Any = None,
) -> list[dict[str, np.ndarray]]:
    """A list of validated session dicts (see `iter_sessions`); same seed, same arrays."""
    return list(iter_sessions(minutes, seed, fps, sessions, smoothing_window, noise))
