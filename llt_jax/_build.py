"""`make_tracker`: the chain of stages for one user, camera and model, checked on the host."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import jax.numpy as jnp
import numpy as np
from jax.typing import ArrayLike

import kinematics as kin

from ._camera import CAMERA_FPS
from ._imu import N_IMU, imu_lever
from ._markers import MARKERS_SHAPE, shape_text
from ._model import N_FEATURES, load_model
from ._tracker import Tracker
from .stages import (
    Clock,
    Extrapolate,
    Floor,
    FootFits,
    ImuFusion,
    ImuHeading,
    LegIk,
    Llt,
    PlantFeet,
    Trunk,
    Window,
    resampling,
)
from .stages._legs import LEG_REACH


def _check_rigid(name: str, value: ArrayLike) -> np.ndarray:
    T = np.asarray(value, np.float64)
    if T.shape != (4, 4):
        raise ValueError(f"{name} must be (4, 4), got {T.shape}")
    if not np.all(np.isfinite(T)):  # checked on the host: no device program
        raise ValueError(f"{name} holds a value that is not finite (NaN or infinity): {T}")
    if np.abs(T[:3, :3].T @ T[:3, :3] - np.eye(3)).max() > 1e-3 or np.abs(T[3] - [0, 0, 0, 1]).max() > 1e-6:
        raise ValueError(f"{name} must be a rigid transform (a rotation, a translation, last row 0 0 0 1)")
    return T


def _imu_fusion(T_waist_camera: np.ndarray, T_camera_imu: ArrayLike, fps: float) -> ImuFusion:
    T_ci = np.asarray(T_camera_imu, np.float64)
    if T_ci.shape != (4, 4) or not np.all(np.isfinite(T_ci)):
        raise ValueError(f"T_camera_imu must be a finite (4, 4) transform, got {T_ci.shape}")
    if np.abs(T_ci[:3, :3].T @ T_ci[:3, :3] - np.eye(3)).max() > 1e-3 or np.linalg.det(T_ci[:3, :3]) < 0:
        raise ValueError("T_camera_imu must be a rigid transform (its rotation is not orthonormal)")
    return ImuFusion(
        R_camera_imu=jnp.asarray(T_ci[:3, :3], jnp.float32),
        R_waist_imu=jnp.asarray(T_waist_camera[:3, :3] @ T_ci[:3, :3], jnp.float32),
        lever=jnp.asarray(imu_lever(T_waist_camera, T_ci)),
        nominal_dt=1.0 / jnp.asarray(fps, jnp.float32),
    )


def _check_inputs(template, T_waist_camera, fps, imu_turn, contact_config):
    """make_tracker's arguments checked on the host: (template, T_waist_camera as float32, and as float64
    of those float32 values)."""
    template = jnp.asarray(template, jnp.float32)
    if template.shape != MARKERS_SHAPE:
        raise ValueError(
            f"template must be {shape_text(*MARKERS_SHAPE)} (foot, marker, xyz), got {template.shape}"
        )
    if not np.all(np.isfinite(np.asarray(template))):
        raise ValueError(
            f"template holds a value that is not finite (NaN or infinity): {np.asarray(template)}"
        )
    T_waist_camera = jnp.asarray(T_waist_camera, jnp.float32)
    T_wc = _check_rigid("T_waist_camera", T_waist_camera)  # float64 of the float32 mount the stages use
    if not (np.isfinite(fps) and fps > 0):
        raise ValueError(f"fps must be a positive number of frames per second, got {fps}")
    if imu_turn not in ("auto", "gyro", "model", "blend"):
        raise ValueError(f"imu_turn must be 'auto', 'gyro', 'model' or 'blend', got {imu_turn!r}")
    if contact_config is not None and not isinstance(contact_config, kin.ContactConfig):
        raise ValueError(
            f"contact_config must be a kinematics.ContactConfig, got {type(contact_config).__name__}"
        )
    return template, T_waist_camera, T_wc


def make_tracker(
    template: ArrayLike,
    T_waist_camera: ArrayLike,
    *,
    fps: float,
    skeleton: kin.Skeleton | None = None,
    model: tuple[Callable, Any, Any] | None = None,
    ik_iterations: int = 4,
    model_fps: float | None = None,
    T_camera_imu: ArrayLike | None = None,
    imu_turn: str = "auto",
    plant_feet: bool = True,
    contact_config: kin.ContactConfig | None = None,
    reach_feet: bool = True,
) -> Tracker:
    """A `Tracker` for one user and camera: the chain of `llt_jax.stages` that its options ask for.

    Args:
      template: (2, 3, 3) the shoe markers in each foot's frame (`calibrate_template` on standing frames).
      T_waist_camera: (4, 4) the mount (waist from camera).
      fps: the recording's nominal frame rate (frames may still be dropped: timestamps give real steps).
      skeleton: the leg chain (`kinematics.skeleton_from_subject`, `calibrate_body`); the template body
        when None.
      model: `(apply_fn, params, config)` from `load_model`; the shipped model when None.
      ik_iterations: Levenberg-Marquardt steps per frame after the warm start (`stages.LegIk`).
      model_fps: the rate the model was trained at (`llt_jax.camera.CAMERA_FPS`, the shipped model's, by
        default). Data at another rate (15, 25, 60 fps for a 30 fps model; `resampling`) is resampled to it
        in the window: each slot at the model's rate is interpolated from the two frames around it (taken
        from the nearer one where only that one saw the foot). The slots follow the nominal `fps`, frame
        by frame; the trunk integrates over the real time steps.
      T_camera_imu: (4, 4) the IMU's pose in the camera frame (a D435i's IMU; the recording's or the
        session's `T_camera_imu`): the chain then has the IMU stages, and the step takes the IMU samples of
        each frame (`llt_jax._imu`). None (the default): vision only.
      imu_turn: "gyro", "model", "blend" (their mean) or "auto" (the default: "model" for a model with
        IMU inputs, else "gyro"): see `stages.ImuHeading`.
      plant_feet: hold a foot that is in contact with the floor where it touched down, and let it go
        smoothly at toe-off (the `PlantFeet` stage; docs/tracker.md, "Planted feet"); False: the avatar's
        feet follow the fitted feet, drift of the trunk estimate and all.
      contact_config: the contact lock's thresholds (`kinematics.ContactConfig()` by default).
      reach_feet: with `plant_feet`, raise a held foot's IK target into the leg's reach where the lock
        moved it beyond (see `stages.PlantFeet`).
    """
    # Over 80 lines with its docstring (every option documented); the body assembles the chain in order.
    template, T_waist_camera, T_wc = _check_inputs(template, T_waist_camera, fps, imu_turn, contact_config)
    model_fps = float(CAMERA_FPS if model_fps is None else model_fps)
    upsample, downsample = resampling(fps, model_fps)
    if upsample == downsample == 1:
        model_fps = float(fps)  # frame for slot: the turn per frame times the data's rate
    skeleton = kin.template_skeleton() if skeleton is None else skeleton
    apply_fn, params, config = load_model() if model is None else model
    model_imu = bool(getattr(config, "imu", False))
    n = int(config.window)
    window = dict(length=n, upsample=upsample, downsample=downsample)
    Ts_neutral = kin.foot_poses(skeleton, skeleton.q_neutral).astype(jnp.float32)
    sole = jnp.mean(skeleton.points_foot[..., 2])
    imu = None if T_camera_imu is None else _imu_fusion(T_wc, T_camera_imu, fps)

    stages: list = [Clock(), Floor(T_waist_camera=T_waist_camera)]
    stages += [imu] if imu is not None else []
    stages += [FootFits(template=template), Window(streams=2, size=N_FEATURES, **window)]
    if imu is not None and model_imu:
        stages.append(
            Window(
                name="imu_window",
                source="imu_summary",
                source_visible="imu_summary_visible",
                out="imu_window",
                streams=1,
                size=N_IMU,
                **window,
            )
        )
    stages.append(
        Llt(
            params=params,
            model_fps=jnp.asarray(model_fps, jnp.float32),
            apply_fn=apply_fn,
            config=config,
            frame_interval=upsample / downsample if upsample > downsample else 1.0,
        )
    )
    if imu is not None:
        stages.append(ImuHeading(turn=imu_turn if imu_turn != "auto" else ("model" if model_imu else "gyro")))
    stages.append(
        Trunk(
            T_waist_camera=T_waist_camera,
            waist_height=jnp.asarray(-(jnp.mean(Ts_neutral[:, 2, 3]) + sole), jnp.float32),
        )
    )
    stages.append(Extrapolate(T_waist_camera=T_waist_camera, Ts_neutral=Ts_neutral))
    if plant_feet:
        stages.append(_plant_feet(skeleton, reach_feet, contact_config))
    stages.append(LegIk(skeleton=skeleton, iterations=int(ik_iterations)))
    return Tracker(
        stages=tuple(stages), skeleton=skeleton, Ts_neutral=Ts_neutral, fps=jnp.asarray(fps, jnp.float32)
    )


def _plant_feet(skeleton: kin.Skeleton, reach_feet: bool, config: kin.ContactConfig | None) -> PlantFeet:
    # the ankle over a flat foot: minus the mean height of its sole points in the foot frame
    floor_height = -jnp.mean(skeleton.points_foot[..., 2], axis=-1)
    reach_feet = bool(reach_feet) and skeleton.legs is not None  # hips and lengths need the leg table
    hips, reach = jnp.zeros((2, 3)), jnp.zeros(2)
    if reach_feet:
        legs = kin.leg_geometry(skeleton)
        # a hair inside full extension, where the IK still converges
        hips, reach = legs.hip_offset, LEG_REACH * (legs.thigh_length + legs.shank_length)
    return PlantFeet(
        floor_height=jnp.asarray(floor_height, jnp.float32),
        hips_waist=jnp.asarray(hips, jnp.float32),
        leg_reach=jnp.asarray(reach, jnp.float32),
        config=kin.ContactConfig() if config is None else config,
        reach_feet=reach_feet,
    )
