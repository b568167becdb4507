"""The leg stages: the feet in the waist frame (lost ones extrapolated), planted feet held in the world,
and the leg IK warm-started from the previous frame."""

from __future__ import annotations

from typing import Any

import jax.numpy as jnp
from jax import Array

import kinematics as kin

from ._base import Signals, Stage, stage, static

REACH_SHIFT_M = 0.02
"""A held foot's target is raised into the leg's reach fully once the lock has moved it this far (metres),
in proportion to the squared shift below that."""


@stage
class Extrapolate(Stage):
    """Reads `T_camera_foot`, `visible`, `time`; writes `targets` (2, 4, 4): the feet in the waist frame,
    a foot that is not seen extrapolated (`kinematics.extrapolate_step`: a short regression line that
    decays to the neutral stance), and `seen`: the same (what the camera view draws; a later stage may
    move `targets`)."""

    name = "extrapolate"
    T_waist_camera: Array
    Ts_neutral: Array
    """Shape: (2, 4, 4). Foot frames of the neutral stance in the waist frame (where lost feet settle)."""
    history: int = static(8)
    horizon_s: float = static(0.3)
    decay_s: float = static(0.4)

    def init(self) -> kin.ExtrapolationState:
        return kin.init_extrapolation(self.history)

    def update(self, state: kin.ExtrapolationState, signals: Signals) -> tuple[Any, Signals]:
        Ts = self.T_waist_camera @ signals["T_camera_foot"]
        state, targets = kin.extrapolate_step(
            state,
            Ts,
            signals["visible"],
            signals["time"],
            self.Ts_neutral,
            horizon_s=self.horizon_s,
            decay_s=self.decay_s,
        )
        return state, {**signals, "targets": targets, "seen": targets}


@stage
class PlantFeet(Stage):
    """Reads `targets`, `visible`, `time`, `T_world_waist`; a foot in contact with the floor is held in the
    world where it touched down and let go smoothly at toe-off (`kinematics.contact_step`): its `targets`
    moved to match (raised into the leg's reach where the shift took it beyond), and `contact` (2,) bool."""

    name = "plant_feet"
    floor_height: Array
    """Shape: (2,). Height of each ankle above the floor when the foot stands flat (the lock's floor)."""
    hips_waist: Array
    """Shape: (2, 3). The hip joint centres in the waist frame (metres)."""
    leg_reach: Array
    """Shape: (2,). The farthest a held ankle is put from its hip (metres)."""
    config: kin.ContactConfig = static(kin.ContactConfig())
    reach_feet: bool = static(True)
    """Raise a held foot's target that lies out of the leg's reach until it is within it
    (`kinematics.within_reach`), so the foot keeps its place on the floor (False for a chain without a
    leg table)."""

    def init(self) -> kin.ContactState:
        return kin.init_contact()

    def update(self, state: kin.ContactState, signals: Signals) -> tuple[Any, Signals]:
        targets, T_world_waist = signals["targets"], signals["T_world_waist"]
        R, t = T_world_waist[:3, :3], T_world_waist[:3, 3]
        p_world = jnp.einsum("ij,fj->fi", R, targets[:, :3, 3]) + t[None]
        state, p_held, planted = kin.contact_step(
            state, p_world, signals["visible"], signals["time"], self.floor_height, self.config
        )
        # the held ankle back in the waist frame: the IK target moves, its orientation stays
        shift_waist = jnp.einsum("ji,fj->fi", R, p_held - p_world)
        p_target = targets[:, :3, 3] + shift_waist
        if self.reach_feet:  # held feet only, faded in with the shift (no jump where it starts)
            raised = kin.within_reach(p_target, self.hips_waist, self.leg_reach, R[2])
            weight = jnp.clip(jnp.sum(shift_waist * shift_waist, -1) / REACH_SHIFT_M**2, 0.0, 1.0)
            p_target = p_target + weight[:, None] * (raised - p_target)
        return state, {**signals, "targets": targets.at[:, :3, 3].set(p_target), "contact": planted}


@stage
class LegIk(Stage):
    """Reads `targets`; writes `q` (J,): the leg chain's joint angles reaching them
    (`kinematics.solve_ik`), warm-started from the previous frame's."""

    name = "ik"
    skeleton: kin.Skeleton
    iterations: int = static(4)
    """Levenberg-Marquardt steps per frame after the warm start (the previous frame's solution is already
    close; tests/test_tracker.py checks the feet land within a millimetre)."""

    def init(self) -> Array:
        return jnp.asarray(self.skeleton.q_neutral, jnp.float32)

    def update(self, q_prev: Array, signals: Signals) -> tuple[Array, Signals]:
        q = kin.solve_ik(self.skeleton, signals["targets"], q_prev, iterations=self.iterations)
        return q, {**signals, "q": q}
