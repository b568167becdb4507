"""How the body moves: a procedural walker with planned footsteps, heel-toe rocking feet and a swaying pelvis.

Nothing here knows about the camera; the walker's output is a `Motion` (poses per frame), which
`training.sim.observe.observe` and `training.data.session.build_session` turn into what the waist camera sees.

Pipeline (docs/simulator.md), one module per step:
1. `training.sim.subject.sample_subject(rng)`: body dimensions and gait style (a dict, stored in the
   session's `subject`).
2. `training.sim.commands.sample_commands(rng, n_frames, fps, subject)`: forward speed, lateral speed and
   turn rate as smooth random processes built from activities with dwell times, low-passed so starts,
   stops and turns ramp (or `scripted_commands(plan, fps)` from a fixed plan); `integrate_path` turns them
   into a smooth trunk path and `classify_segments` gives the `segment` class of each frame.
3. `training.sim.footsteps.plan_footsteps` walks along the path (one Python iteration per footstep)
   placing alternating footholds, with cadence and step length following speed; `feet_trajectories`
   gives the feet per frame (stance fixed on the floor, heel rocker after heel strike, toe rocker before
   toe off, minimum-jerk swing with lift).
4. `training.sim.body`: the pelvis (bob, lateral sway, yaw sway, roll, pitch, kept within reach of the
   legs) and the knees by two-link IK.
`training.sim.gait_stats.measure_gait(motion)` measures the result as ../shared/data/bandai-walk/GAIT-STATS.md
measures the real clips.

Public API: `Motion`, `simulate_motion(rng, minutes, fps=30.0, subject=None, plan=None) -> Motion`,
`SIMULATOR_VERSION`. Sessions (the walker seen by a sampled camera rig) are made by
`training.data.simulated`.
Batching: numpy over frames; float64 inside, poses returned as float64 (sessions store float32).
"""

from __future__ import annotations

from typing import Any, NamedTuple

import numpy as np

from llt_jax.camera import CAMERA_FPS
from training.sim.body import leg_joints, pelvis_trajectory
from training.sim.commands import classify_segments, integrate_path, sample_commands, scripted_commands
from training.sim.footsteps import feet_trajectories, plan_footsteps
from training.sim.subject import sample_subject

SIMULATOR_VERSION = 1


class Motion(NamedTuple):
    """Poses of one recording; the only thing the camera model needs (plus the subject for the file).

    T_world_waist (T, 4, 4): the pelvis, x forward, y left, z up when upright, world z up.
    T_world_foot (T, 2, 4, 4): each foot, origin at the ankle joint, x to the toes, z up when flat.
    legs_world (T, 2, 3, 3): hip, knee, ankle positions per leg (for leg occlusion); or None.
    segment (T,) int8: 0 stand, 1 straight, 2 turn left, 3 turn right, 4 other.
    fps: frames per second. subject: dict of body dimensions (JSON-serialisable).
    contact (T, 2) bool or None: ground truth stance (the foot carries weight on the floor).
    """

    T_world_waist: np.ndarray
    T_world_foot: np.ndarray
    legs_world: np.ndarray | None
    segment: np.ndarray
    fps: float
    subject: dict
    contact: np.ndarray | None = None


def simulate_motion(
    rng: np.random.Generator,
    minutes: float,
    fps: float = CAMERA_FPS,
    subject: dict[str, Any] | None = None,
    plan=None,
) -> Motion:
    """A walk of `minutes` at `fps`: commands -> path -> footsteps -> feet, pelvis, legs, segments.

    With `plan` (see `scripted_commands`) the commands follow it and `minutes` is ignored."""
    if minutes <= 0 or fps <= 0:
        raise ValueError(f"simulate_motion: minutes and fps must be positive, got {minutes}, {fps}")
    subject = sample_subject(rng) if subject is None else dict(subject)
    if plan is None:
        n = max(2, int(round(minutes * 60.0 * fps)))
        cmd = sample_commands(rng, n, fps, subject)
    else:
        cmd = scripted_commands(plan, fps)
        n = len(cmd.v_fwd)
    path_xy, psi = integrate_path(cmd, fps)
    steps, periods = plan_footsteps(path_xy, psi, cmd, fps, subject)
    feet, contact = feet_trajectories(steps, periods, n, fps, subject)
    T_world_waist = pelvis_trajectory(path_xy, psi, steps, feet, fps, subject, rng)
    legs = leg_joints(T_world_waist, feet, subject)
    return Motion(
        T_world_waist=T_world_waist,
        T_world_foot=feet,
        legs_world=legs,
        segment=classify_segments(cmd),
        fps=float(fps),
        subject=subject,
        contact=contact,
    )
