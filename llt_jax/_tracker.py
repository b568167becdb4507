"""The streaming tracker: shoe markers in, the embodied avatar out, one jitted call per frame.

DESIGN.md's pipeline, composed. Per frame t with timestamp tau_t:

1. The trunk moves by the previous frame's estimate over the real time step `dt = tau_t - tau_{t-1}`:
   `psi_t = psi_{t-1} + omega_{t-1} dt`, `p_t = p_{t-1} + dt R(psi_{t-1}) v_{t-1}`, with
   `omega = theta * fps` (the model predicts the turn per frame at the data's nominal rate). For the nominal
   step this is exactly `integrate_labels`; after a dropped frame the turn and the path scale with the
   time that really passed.
2. Both feet are fitted (`fit_feet`) and their features (`features_from_fit`, floor frame) pushed into a
   ring buffer of N frames. The buffer starts as N invisible frames, so a recording that begins with no
   feet in view needs no special case: the model masks them.
3. The LLT on the buffer; the last frame's output is this frame's `(v_fwd, v_left, theta)`.
4. The trunk pose: heading psi_t, roll and pitch from the floor normal seen by the camera, the standing
   waist height of the skeleton.
5. The feet in the waist frame; a foot that is not seen is extrapolated (`kinematics.extrapolate_step`:
   a short regression line that decays to the neutral stance); a foot in contact with the floor is held
   in the world where it touched down and let go smoothly at toe-off (`kinematics.contact_step`, with
   `plant_feet`, the default), its IK target moved to match; leg IK warm-started from the previous
   frame's angles.

With an IMU (`make_tracker(..., T_camera_imu=...)`; `llt_jax._imu`), the IMU samples since the previous frame
come with each frame as a fixed-size, masked array, and where they are valid: gravity from the
accelerometer (a complementary filter) replaces the floor normal in the fits and the trunk's tilt; psi is
the gyro's bias-corrected heading, and the frame's turn estimate (what step 1 of the next frame would
integrate without IMU) is the gyro's rate half a frame ahead or the IMU model's (`Tracker.imu_turn`); a
model trained with IMU inputs (`LLTConfig.imu`) gets the per-frame IMU summary as an extra input stream.
A frame without valid IMU data is tracked from vision alone.

`TrackerState` is a pytree; `tracker_step` is one jitted call with no host round trip and no
recompilation from frame to frame. `track_batch` (`llt_jax._batch`) runs a whole recording at once (fits and the LLT over
every window vectorised, the integration by cumulative sums, the feet and IK in one `lax.scan`) and gives
the same trajectory as stepping frame by frame (tests/test_tracker.py).
"""

from __future__ import annotations

import dataclasses
import functools
import math
from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax import Array
from jax.typing import ArrayLike

import kinematics as kin
from kinematics._geometry import floor_frame, make_transform, rot_z

from ._imu import MAX_IMU_SAMPLES, N_IMU, ImuFrame, ImuState, imu_lever, imu_step, init_imu
from ._model import N_FEATURES
from ._procrustes import features_from_fit, fit_feet
from ._trajectory import integrate_labels


@functools.partial(
    jax.tree_util.register_dataclass,
    data_fields=[
        "params",
        "template",
        "T_waist_camera",
        "skeleton",
        "Ts_neutral",
        "waist_height",
        "fps",
        "model_fps",
        "R_camera_imu",
        "R_waist_imu",
        "imu_lever",
        "floor_height",
        "hips_waist",
        "leg_reach",
    ],
    meta_fields=[
        "apply_fn",
        "imu",
        "model_imu",
        "imu_turn",
        "window",
        "ik_iterations",
        "history",
        "horizon_s",
        "decay_s",
        "upsample",
        "downsample",
        "plant_feet",
        "contact_config",
        "reach_feet",
        "model_rate",
    ],
)
@dataclasses.dataclass(frozen=True)
class Tracker:
    """Everything constant over a recording: the model, the shoe template, the mount and the body.

    Build it with `make_tracker`. It is a pytree (the model function and sizes are static), so it can be
    passed to jitted functions; one `Tracker` compiles `tracker_step` once.
    """

    params: Any
    template: Array
    """Shape: (2, 3, 3). Marker positions in each foot's frame (standing calibration)."""
    T_waist_camera: Array
    """Shape: (4, 4). The camera mount."""
    skeleton: kin.Skeleton
    Ts_neutral: Array
    """Shape: (2, 4, 4). Foot frames of the neutral stance in the waist frame (where lost feet settle)."""
    waist_height: Array
    """Shape: (). Height of the waist above the floor when standing (metres)."""
    fps: Array
    """Shape: (). The data's nominal frame rate."""
    model_fps: Array
    """Shape: (). The rate the model's window runs at: its turn per window slot times this is rad/s."""
    R_camera_imu: Array | None
    """Shape: (3, 3). The IMU's axes in the camera frame (None without IMU)."""
    R_waist_imu: Array | None
    """Shape: (3, 3). IMU to waist coordinates (None without IMU)."""
    imu_lever: Array | None
    """Shape: (3,). The IMU's position relative to the waist's origin, IMU axes (None without IMU)."""
    floor_height: Array
    """Shape: (2,). Height of each ankle (foot frame origin) above the floor when the foot stands flat
    (metres): the floor level of the contact lock."""
    hips_waist: Array
    """Shape: (2, 3). The hip joint centres in the waist frame (metres)."""
    leg_reach: Array
    """Shape: (2,). The farthest a held ankle is put from its hip (metres; unused for a chain without a
    leg table)."""
    apply_fn: Callable[[Any, Array, Array], Array]
    imu: bool
    """The step takes IMU samples and fuses them (`llt_jax._imu`)."""
    model_imu: bool
    """The model takes the IMU summary (`LLTConfig.imu`)."""
    imu_turn: str
    """Where the IMU is valid, the estimate of the turn to the next frame is the gyro's rate extrapolated
    half a frame ahead ("gyro"), the model's estimate ("model": a model with IMU inputs sees the gyro's
    rates of the whole window), or their mean ("blend"). The heading itself is the gyro's in every case.
    Chosen on the validation sessions (docs/training.md, "IMU fusion"): the IMU model's on the real clips,
    the gyro's for a model without IMU inputs."""
    window: int
    ik_iterations: int = 4
    history: int = 8
    horizon_s: float = 0.3
    decay_s: float = 0.4
    upsample: int = 1
    """p of `resampling`: the window gets `upsample` slots at the model's rate ..."""
    downsample: int = 1
    """... for every `downsample` frames of data (`_frame_slots`, `_slot_features`)."""
    plant_feet: bool = True
    """A foot in contact with the floor is held where it touched down (`kinematics.contact_step`) and the
    leg IK solves for the held position; False: the IK targets are the fitted (or extrapolated) feet."""
    contact_config: kin.ContactConfig = kin.ContactConfig()
    """The contact lock's thresholds."""
    reach_feet: bool = True
    """With `plant_feet`: the IK target of a held foot that lies out of the leg's reach is raised until it
    is within it (`kinematics.within_reach`), so the foot keeps its place on the floor (False for a chain
    without a leg table)."""
    model_rate: bool = False
    """The model takes the camera's frame interval (`LLTConfig.rate_input`): `frame_interval` is given."""

    @property
    def frame_interval(self) -> float:
        """The camera's frame interval in model frames, as a model with `rate_input` takes it: p / q
        where the window is upsampled (2 at 15 fps for a 30 fps model, 1.2 at 25 fps), else 1 (every
        k-th frame enters the window, or frame for slot)."""
        return self.upsample / self.downsample if self.upsample > self.downsample else 1.0

    def model_inputs(self) -> dict[str, Any]:
        """The model's optional keyword inputs that follow from the tracker (the frame interval)."""
        if not self.model_rate:
            return {}
        return {"frame_interval": jnp.full((1,), self.frame_interval, jnp.float32)}

    @property
    def max_slots(self) -> int:
        """The most slots one frame adds: ceil(p / q)."""
        return -(-self.upsample // self.downsample)


def resampling(fps: float, model_fps: float) -> tuple[int, int]:
    """`(p, q)`: the tracker's window gets p slots at the model's rate for every q frames of data at `fps`,
    `p / q` the ratio `model_fps / fps` as a fraction with a small denominator (up to 16, more for data
    over 16 times the model's rate), within 1 %: (2, 1) at 15 fps for a 30 fps model, (1, 2) at 60 fps,
    (6, 5) at 25 fps, (3, 100) at 1000 fps; (1, 1) where the rates are within 5 % (frame for slot)."""
    import fractions

    ratio = float(model_fps) / float(fps)
    if abs(ratio - 1.0) <= 0.05:
        return 1, 1
    # denominators up to 16 for rates up to the model's; more for faster data, so that p / q stays close
    frac = fractions.Fraction(ratio).limit_denominator(max(16, math.ceil(16.0 / ratio)))
    if frac.numerator == 0 or abs(frac.numerator / frac.denominator / ratio - 1.0) > 0.01:
        raise ValueError(f"cannot resample {fps:g} fps data for a {model_fps:g} fps model")
    return frac.numerator, frac.denominator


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
    """A `Tracker` for one user and camera.

    Args:
      template: (2, 3, 3) the shoe markers in each foot's frame (`calibrate_template` on standing frames).
      T_waist_camera: (4, 4) the mount (waist from camera).
      fps: the recording's nominal frame rate (frames may still be dropped: timestamps give real steps).
      skeleton: the leg chain (`kinematics.skeleton_from_subject`, `calibrate_body`); the template body
        when None.
      model: `(apply_fn, params, config)` from `load_model`; the shipped model when None.
      ik_iterations: Levenberg-Marquardt steps per frame after the warm start (4: the previous frame's
        solution is already close; tests/test_tracker.py checks the feet land within a millimetre).
      model_fps: the rate the model was trained at (`llt_jax.CAMERA_FPS`, the shipped model's, by
        default). Data at another rate (15, 25, 60 fps for a 30 fps model; `resampling`) is resampled to it
        in the window: each slot at the model's rate is interpolated from the two frames around it (taken
        from the nearer one where only that one saw the foot). The slots follow the nominal `fps`, frame
        by frame; the trunk integrates over the real time steps.
      T_camera_imu: (4, 4) the IMU's pose in the camera frame (a D435i's IMU; the recording's or the
        session's `T_camera_imu`): the step then takes the IMU samples of each frame and fuses them
        (`llt_jax._imu`). None (the default): vision only.
      imu_turn: "gyro", "model", "blend" (their mean) or "auto" (the default: "model" for a model with
        IMU inputs, else "gyro"): see `Tracker.imu_turn`.
      plant_feet: hold a foot that is in contact with the floor where it touched down, and let it go
        smoothly at toe-off (`kinematics.contact_step`; docs/tracker.md, "Planted feet"); False: the
        avatar's feet follow the fitted feet, drift of the trunk estimate and all.
      contact_config: the contact lock's thresholds (`kinematics.ContactConfig()` by default).
      reach_feet: with `plant_feet`, raise a held foot's IK target into the leg's reach where the lock
        moved it beyond (see `Tracker.reach_feet`).
    """
    from ._model import load_model

    template = jnp.asarray(template, jnp.float32)
    if template.shape != (2, 3, 3):
        raise ValueError(f"template must be (2, 3, 3) (foot, marker, xyz), got {template.shape}")
    T_waist_camera = jnp.asarray(T_waist_camera, jnp.float32)
    if T_waist_camera.shape != (4, 4):
        raise ValueError(f"T_waist_camera must be (4, 4), got {T_waist_camera.shape}")
    for name, value in (("template", template), ("T_waist_camera", T_waist_camera)):
        if not np.all(np.isfinite(np.asarray(value))):  # checked on the host: no device program
            raise ValueError(
                f"{name} holds a value that is not finite (NaN or infinity): {np.asarray(value)}"
            )
    T = np.asarray(T_waist_camera, np.float64)
    if np.abs(T[:3, :3].T @ T[:3, :3] - np.eye(3)).max() > 1e-3 or np.abs(T[3] - [0, 0, 0, 1]).max() > 1e-6:
        raise ValueError(
            "T_waist_camera must be a rigid transform (a rotation, a translation, last row 0 0 0 1)"
        )
    if not (np.isfinite(fps) and fps > 0):
        raise ValueError(f"fps must be a positive number of frames per second, got {fps}")
    from ._camera import CAMERA_FPS

    model_fps = float(CAMERA_FPS if model_fps is None else model_fps)
    upsample, downsample = resampling(fps, model_fps)
    if upsample == downsample == 1:
        model_fps = float(fps)  # frame for slot: the turn per frame times the data's rate
    skeleton = kin.template_skeleton() if skeleton is None else skeleton
    apply_fn, params, config = load_model() if model is None else model
    if imu_turn not in ("auto", "gyro", "model", "blend"):
        raise ValueError(f"imu_turn must be 'auto', 'gyro', 'model' or 'blend', got {imu_turn!r}")
    R_camera_imu = R_waist_imu = lever = None
    if T_camera_imu is not None:
        T_ci = np.asarray(T_camera_imu, np.float64)
        if T_ci.shape != (4, 4) or not np.all(np.isfinite(T_ci)):
            raise ValueError(f"T_camera_imu must be a finite (4, 4) transform, got {T_ci.shape}")
        if np.abs(T_ci[:3, :3].T @ T_ci[:3, :3] - np.eye(3)).max() > 1e-3 or np.linalg.det(T_ci[:3, :3]) < 0:
            raise ValueError("T_camera_imu must be a rigid transform (its rotation is not orthonormal)")
        R_camera_imu = jnp.asarray(T_ci[:3, :3], jnp.float32)
        R_waist_imu = jnp.asarray(np.asarray(T_waist_camera, np.float64)[:3, :3] @ T_ci[:3, :3], jnp.float32)
        lever = jnp.asarray(imu_lever(T_waist_camera, T_ci))
    if contact_config is not None and not isinstance(contact_config, kin.ContactConfig):
        raise ValueError(
            f"contact_config must be a kinematics.ContactConfig, got {type(contact_config).__name__}"
        )
    Ts_neutral = kin.foot_poses(skeleton, skeleton.q_neutral).astype(jnp.float32)
    sole = jnp.mean(skeleton.points_foot[..., 2])
    waist_height = -(jnp.mean(Ts_neutral[:, 2, 3]) + sole)
    # the ankle over a flat foot: minus the mean height of its sole points in the foot frame
    floor_height = -jnp.mean(skeleton.points_foot[..., 2], axis=-1)
    reach_feet = bool(reach_feet) and skeleton.legs is not None  # hips and lengths need the leg table
    hips, reach = jnp.zeros((2, 3)), jnp.zeros(2)
    if reach_feet:
        legs = kin.leg_geometry(skeleton)
        # a hair inside full extension, where the IK still converges
        hips, reach = legs.hip_offset, LEG_REACH * (legs.thigh_length + legs.shank_length)
    return Tracker(
        params=params,
        template=template,
        T_waist_camera=T_waist_camera,
        skeleton=skeleton,
        Ts_neutral=Ts_neutral,
        waist_height=jnp.asarray(waist_height, jnp.float32),
        fps=jnp.asarray(fps, jnp.float32),
        model_fps=jnp.asarray(model_fps, jnp.float32),
        R_camera_imu=R_camera_imu,
        R_waist_imu=R_waist_imu,
        imu_lever=lever,
        floor_height=jnp.asarray(floor_height, jnp.float32),
        hips_waist=jnp.asarray(hips, jnp.float32),
        leg_reach=jnp.asarray(reach, jnp.float32),
        apply_fn=apply_fn,
        imu=R_camera_imu is not None,
        model_imu=bool(getattr(config, "imu", False)),
        imu_turn=imu_turn if imu_turn != "auto" else ("model" if getattr(config, "imu", False) else "gyro"),
        window=int(config.window),
        ik_iterations=int(ik_iterations),
        upsample=upsample,
        downsample=downsample,
        plant_feet=bool(plant_feet),
        contact_config=kin.ContactConfig() if contact_config is None else contact_config,
        reach_feet=reach_feet,
        model_rate=bool(getattr(config, "rate_input", False)),
    )


class TrackerState(NamedTuple):
    """What the tracker carries from one frame to the next (a pytree of fixed shapes)."""

    features: Array
    """Shape: (N, 2, 9). The last N frames' features, oldest first (zeros where invisible)."""
    visible: Array
    """Shape: (N, 2) bool."""
    position: Array
    """Shape: (2,). Trunk position on the floor (world, metres) at the last frame."""
    yaw: Array
    """Shape: (). Trunk heading at the last frame (radians, unwrapped)."""
    velocity: Array
    """Shape: (3,). The last frame's estimate (v_fwd, v_left in m/s, omega in rad/s)."""
    time: Array
    """Shape: (). Timestamp of the last frame."""
    frames: Array
    """Shape: () int32. Frames processed."""
    extrapolation: kin.ExtrapolationState
    q: Array
    """Shape: (J,). The last frame's joint angles (IK warm start)."""
    last_features: Array | None = None
    """Shape: (2, 9). The last frame's own features (the window's slots may be resampled from it)."""
    last_visible: Array | None = None
    """Shape: (2,) bool."""
    imu: ImuState | None = None
    """The IMU fusion's state (None for a tracker without IMU)."""
    imu_offset: Array | None = None
    """Shape: (). The trunk heading minus the gyro's (set while the IMU is not valid)."""
    imu_window: Array | None = None
    """Shape: (N, N_IMU). The window's IMU summaries (a model with IMU inputs; else None)."""
    imu_window_valid: Array | None = None
    """Shape: (N,) bool."""
    last_imu: Array | None = None
    """Shape: (N_IMU,). The last frame's own IMU summary."""
    last_imu_valid: Array | None = None
    """Shape: () bool."""
    contact: kin.ContactState | None = None
    """The contact lock's state (None for a tracker made with `plant_feet=False`)."""


class TrackerFrame(NamedTuple):
    """One frame of the tracker's output (leading time axis from `track_batch`)."""

    time: Array
    """Shape: (). Timestamp (seconds)."""
    labels: Array
    """Shape: (3,). The model's estimate for this frame: (v_fwd, v_left) m/s and theta (radians per frame)."""
    angular_speed: Array
    """Shape: (). theta * model_fps, rad/s."""
    T_world_waist: Array
    """Shape: (4, 4). The trunk in the world (z up, x = initial heading)."""
    Ts_waist_foot: Array
    """Shape: (2, 4, 4). The IK targets: fitted foot poses where seen, extrapolated where not, a planted
    foot's moved to where it is held (`Ts_waist_seen` has them before that)."""
    Ts_world_foot: Array
    """Shape: (2, 4, 4). The avatar's feet (forward kinematics of `q`) in the world."""
    q: Array
    """Shape: (J,). Joint angles (`skeleton.joint_names`)."""
    fit_kind: Array
    """Shape: (2,) int8. 2 = 3D fit, 1 = planar fit, 0 = not seen."""
    marker_visible: Array
    """Shape: (2, 3) bool."""
    imu_valid: Array | None = None
    """Shape: () bool. This frame fused valid IMU data (always False for a tracker without IMU)."""
    contact: Array | None = None
    """Shape: (2,) bool. The foot is planted: held in the world where it touched down (always False for a
    tracker made with `plant_feet=False`)."""
    Ts_waist_seen: Array | None = None
    """Shape: (2, 4, 4). The feet as fitted (where seen) or extrapolated, before a planted foot is held:
    what the camera view draws over the markers."""


def init_state(tracker: Tracker, time: ArrayLike = 0.0, device: jax.Device | None = None) -> TrackerState:
    """The state before the first frame: an empty (invisible) window, the trunk at the origin facing +x.

    The arrays are committed to `device` (default: the first device), as the step's outputs are, so that
    the second frame does not compile the step again."""
    n = tracker.window
    state = TrackerState(
        features=jnp.zeros((n, 2, N_FEATURES), jnp.float32),
        visible=jnp.zeros((n, 2), bool),
        position=jnp.zeros(2, jnp.float32),
        yaw=jnp.zeros((), jnp.float32),
        velocity=jnp.zeros(3, jnp.float32),
        time=jnp.asarray(time, jnp.float32),
        frames=jnp.zeros((), jnp.int32),
        extrapolation=kin.init_extrapolation(tracker.history),
        q=jnp.asarray(tracker.skeleton.q_neutral, jnp.float32),
        last_features=jnp.zeros((2, N_FEATURES), jnp.float32),
        last_visible=jnp.zeros(2, bool),
    )
    if tracker.imu:
        state = state._replace(imu=init_imu(), imu_offset=jnp.zeros((), jnp.float32))
    if tracker.plant_feet:
        state = state._replace(contact=kin.init_contact())
    if tracker.imu and tracker.model_imu:
        state = state._replace(
            imu_window=jnp.zeros((n, N_IMU), jnp.float32),
            imu_window_valid=jnp.zeros(n, bool),
            last_imu=jnp.zeros(N_IMU, jnp.float32),
            last_imu_valid=jnp.zeros((), bool),
        )
    return jax.device_put(state, jax.devices()[0] if device is None else device)


def _check_frame(markers, marker_visible, floor_normal_camera):
    markers = jnp.asarray(markers, jnp.float32)
    marker_visible = jnp.asarray(marker_visible, bool)
    normal = jnp.asarray(floor_normal_camera, jnp.float32)
    if markers.shape[-3:] != (2, 3, 3) or marker_visible.shape != markers.shape[:-1]:
        raise ValueError(
            f"markers must be (..., 2, 3, 3) and marker_visible (..., 2, 3); got {markers.shape} and "
            f"{marker_visible.shape}"
        )
    if normal.shape[-1:] != (3,):
        raise ValueError(f"floor_normal_camera must be (..., 3), got {normal.shape}")
    return markers, marker_visible, normal


def _safe_normal(tracker: Tracker, normal: Array) -> Array:
    """The measured floor normal, or (where it is missing or not finite) the upright mount's."""
    default = tracker.T_waist_camera[:3, :3].T @ jnp.array([0.0, 0.0, 1.0], jnp.float32)
    norm = jnp.linalg.norm(jnp.where(jnp.isfinite(normal), normal, 0.0), axis=-1, keepdims=True)
    ok = jnp.all(jnp.isfinite(normal), axis=-1, keepdims=True) & (norm > 0.5)
    return jnp.where(ok, normal, default)


def _features(tracker: Tracker, markers, marker_visible, normal):
    fit = fit_feet(markers, marker_visible, tracker.template, normal)
    features, visible = features_from_fit(fit, normal)
    T_camera_foot = make_transform(fit.R_camera_foot, fit.t_camera_foot)
    return features, visible, fit.fit_kind, T_camera_foot


def _trunk(tracker: Tracker, position: Array, yaw: Array, normal: Array) -> Array:
    """T_world_waist from the floor position and heading and the floor normal seen by the camera."""
    R_waist_camera = tracker.T_waist_camera[:3, :3]
    up_waist = jnp.einsum("ij,...j->...i", R_waist_camera, normal)
    # Columns of floor_frame: the heading frame's axes in waist coordinates (x = waist x on the floor).
    R_heading_waist = jnp.swapaxes(floor_frame(up_waist, jnp.array([1.0, 0.0, 0.0], jnp.float32)), -1, -2)
    R = rot_z(yaw) @ R_heading_waist
    t = jnp.concatenate(
        [position, jnp.broadcast_to(tracker.waist_height, position.shape[:-1])[..., None]], -1
    )
    return make_transform(R, t)


REACH_SHIFT_M = 0.02
"""A held foot's target is raised into the leg's reach fully once the lock has moved it this far (metres),
in proportion to the squared shift below that."""
LEG_REACH = 0.995
"""A held ankle is kept within this fraction of the thigh plus the shank from its hip."""


def _legs(tracker: Tracker, extrapolation, contact, q_prev, T_camera_foot, visible, time, T_world_waist):
    """Feet in the waist frame (lost ones extrapolated), planted feet held in the world, and warm-started
    IK: (extrapolation, contact state, targets (2, 4, 4), q (J,), in contact (2,) bool, the feet before
    the hold (2, 4, 4))."""
    Ts = tracker.T_waist_camera @ T_camera_foot
    extrapolation, targets = kin.extrapolate_step(
        extrapolation,
        Ts,
        visible,
        time,
        tracker.Ts_neutral,
        horizon_s=tracker.horizon_s,
        decay_s=tracker.decay_s,
    )
    planted = jnp.zeros(2, bool)
    seen = targets
    if tracker.plant_feet:
        R, t = T_world_waist[:3, :3], T_world_waist[:3, 3]
        p_world = jnp.einsum("ij,fj->fi", R, targets[:, :3, 3]) + t[None]
        contact, p_held, planted = kin.contact_step(
            contact, p_world, visible, time, tracker.floor_height, tracker.contact_config
        )
        # the held ankle back in the waist frame: the IK target moves, its orientation stays
        shift_waist = jnp.einsum("ji,fj->fi", R, p_held - p_world)
        p_target = targets[:, :3, 3] + shift_waist
        if tracker.reach_feet:  # held feet only, faded in with the shift (no jump where it starts)
            raised = kin.within_reach(p_target, tracker.hips_waist, tracker.leg_reach, R[2])
            weight = jnp.clip(jnp.sum(shift_waist * shift_waist, -1) / REACH_SHIFT_M**2, 0.0, 1.0)
            p_target = p_target + weight[:, None] * (raised - p_target)
        targets = targets.at[:, :3, 3].set(p_target)
    q = kin.solve_ik(tracker.skeleton, targets, q_prev, iterations=tracker.ik_iterations)
    return extrapolation, contact, targets, q, planted, seen


NEAREST_SLOT = 0.25
"""A slot within this fraction of a frame interval from a frame that saw the foot, where the other frame
did not, takes that frame's features (else it is invisible)."""


def _frame_slots(tracker: Tracker, i):
    """(first slot index, number of slots) that frame `i` (int, any shape) adds to the window: slot m at
    the model's rate sits at frame m q / p, and frame i adds the slots in (i - 1, i] (frame 0: slot 0).
    Integer arithmetic, so the step and the batch agree exactly."""
    p, q = tracker.upsample, tracker.downsample
    last = (p * i) // q
    first = jnp.where(i > 0, (p * (i - 1)) // q + 1, 0)
    return first, last - first + 1


def slot_rule(w, prev, prev_visible, this, this_visible):
    """A window slot at fraction w of the way from the previous frame (prev (..., S, F), prev_visible
    (..., S)) to this one: interpolated where both frames saw the foot, else taken from the nearer frame
    where that one saw it (within `NEAREST_SLOT` of it), else invisible; w = 1 is this frame itself.
    w (..., 1) broadcasts against the visibility. Returns (slot (..., S, F), slot_visible (..., S)). The
    trainer's rate emulation (`training.data.windows.emulate_rate`) uses the same rule."""
    own = w >= 1.0  # the frame itself
    near = w >= 1.0 - NEAREST_SLOT  # close enough to this frame to stand for it
    near_prev = w <= NEAREST_SLOT  # ... or to the previous frame
    both = prev_visible & this_visible
    interpolated = prev + (this - prev) * w[..., None]
    from_frame = (own | near) & this_visible
    from_prev = ~own & near_prev & prev_visible
    slot = jnp.where(
        (own | ~both)[..., None],
        jnp.where(from_frame[..., None], this, jnp.where(from_prev[..., None], prev, 0.0)),
        interpolated,
    )
    return slot, jnp.where(own, this_visible, both | from_frame | from_prev)


def _slot_features(tracker: Tracker, first, i, prev, prev_visible, features, visible):
    """The `max_slots` candidate slots (K, 2, 9), (K, 2) that frame `i` may add, from slot `first` on
    (the first `_frame_slots` count of them are used), by `slot_rule`."""
    p, q = tracker.upsample, tracker.downsample
    m = first + jnp.arange(tracker.max_slots)
    w = (m * q - (i - 1) * p).astype(features.dtype) / p  # (K,), in (0, 1] for the used slots
    return slot_rule(w[:, None], prev[None], prev_visible[None], features[None], visible[None])


def _push(tracker: Tracker, frames, window, window_visible, last, last_visible, x, x_visible):
    """The window (N, S, F), (N, S) after this frame's x (S, F), x_visible (S,), at the model's rate
    (`resampling`); `last`, `last_visible`: the previous frame's. Feet (S = 2) and the IMU (S = 1) alike."""
    if tracker.upsample == tracker.downsample:
        return (
            jnp.concatenate([window[1:], x[None]], 0),
            jnp.concatenate([window_visible[1:], x_visible[None]], 0),
        )
    first, count = _frame_slots(tracker, frames)
    slots, slots_visible = _slot_features(tracker, first, frames, last, last_visible, x, x_visible)
    n = tracker.window
    out = jax.lax.dynamic_slice_in_dim(jnp.concatenate([window, slots], 0), count, n, 0)
    out_visible = jax.lax.dynamic_slice_in_dim(
        jnp.concatenate([window_visible, slots_visible], 0), count, n, 0
    )
    return out, out_visible


def _imu_normal(tracker: Tracker, imu: ImuFrame | None, normal: Array) -> Array:
    """Gravity's up in the camera frame where the IMU is valid, else the (safe) floor normal."""
    if imu is None:
        return normal
    up_camera = jnp.einsum("ij,...j->...i", tracker.R_camera_imu, imu.up)
    return jnp.where(imu.valid[..., None], up_camera, normal)


def _imu_heading(tracker: Tracker, imu: ImuFrame, yaw, offset, theta_fps):
    """(yaw, omega, offset) where the IMU is valid: the gyro's heading (plus `offset`, the trunk's minus the
    gyro's, kept while valid), and as the turn rate to the next frame the gyro's rate half a frame ahead
    (`imu_turn` "gyro") or the model's (`imu_turn` "model"); where not valid the integrated `yaw`, the
    model's turn, and the offset re-taken."""
    ahead = {"model": theta_fps, "gyro": imu.rate_ahead, "blend": 0.5 * (theta_fps + imu.rate_ahead)}[
        tracker.imu_turn
    ]
    yaw = jnp.where(imu.valid, imu.yaw + offset, yaw)
    omega = jnp.where(imu.valid, ahead, theta_fps)
    return yaw, omega, jnp.where(imu.valid, offset, yaw - imu.yaw)


def _step(
    tracker: Tracker,
    state: TrackerState,
    markers,
    marker_visible,
    floor_normal_camera,
    time,
    imu_samples=None,
    imu_mask=None,
):
    time = jnp.asarray(time, jnp.float32)
    normal = _safe_normal(tracker, floor_normal_camera)
    # 1. move the trunk by the previous estimate over the real time step
    dt = jnp.where(state.frames > 0, jnp.maximum(time - state.time, 0.0), 0.0)
    v = state.velocity
    positions, yaws = integrate_labels(
        jnp.stack([v[0], v[1], dt * v[2]])[None], dt[None], p0=state.position, yaw0=state.yaw
    )
    position, yaw = positions[1], yaws[1]
    imu_state = imu = None
    if tracker.imu:
        imu_state, imu = imu_step(
            state.imu, imu_samples, imu_mask, dt, tracker.R_waist_imu, 1.0 / tracker.fps, tracker.imu_lever
        )
        normal = _imu_normal(tracker, imu, normal)
    # 2. fit the feet, push the features
    features, visible, fit_kind, T_camera_foot = _features(tracker, markers, marker_visible, normal)
    window, window_visible = _push(
        tracker,
        state.frames,
        state.features,
        state.visible,
        state.last_features,
        state.last_visible,
        features,
        visible,
    )
    # 3. the LLT, last frame
    model_imu = {}
    imu_window = imu_window_valid = None
    if tracker.imu and tracker.model_imu:
        imu_window, imu_window_valid = _push(
            tracker,
            state.frames,
            state.imu_window[:, None],
            state.imu_window_valid[:, None],
            state.last_imu[None],
            state.last_imu_valid[None],
            imu.summary[None],
            imu.valid[None],
        )
        imu_window, imu_window_valid = imu_window[:, 0], imu_window_valid[:, 0]
        model_imu = {"imu": imu_window[None], "imu_valid": imu_window_valid[None]}
    labels = tracker.apply_fn(
        tracker.params,
        window[None],
        window_visible[None],
        last_only=True,
        **model_imu,
        **tracker.model_inputs(),
    )[0, -1]
    omega = labels[2] * tracker.model_fps
    imu_offset = None
    if tracker.imu:
        yaw, omega, imu_offset = _imu_heading(tracker, imu, yaw, state.imu_offset, omega)
    # 4, 5. trunk, feet, legs
    T_world_waist = _trunk(tracker, position, yaw, normal)
    extrapolation, contact, targets, q, planted, seen = _legs(
        tracker, state.extrapolation, state.contact, state.q, T_camera_foot, visible, time, T_world_waist
    )
    new_state = TrackerState(
        features=window,
        visible=window_visible,
        position=position,
        yaw=yaw,
        velocity=jnp.stack([labels[0], labels[1], omega]),
        time=time,
        frames=state.frames + 1,
        extrapolation=extrapolation,
        q=q,
        last_features=features,
        last_visible=visible,
        imu=imu_state,
        imu_offset=imu_offset,
        imu_window=imu_window,
        imu_window_valid=imu_window_valid,
        last_imu=None if imu_window is None else imu.summary,
        last_imu_valid=None if imu_window is None else imu.valid,
        contact=contact,
    )
    out = TrackerFrame(
        time=time,
        labels=labels,
        angular_speed=omega,
        T_world_waist=T_world_waist,
        Ts_waist_foot=targets,
        Ts_world_foot=T_world_waist @ kin.foot_poses(tracker.skeleton, q),
        q=q,
        fit_kind=fit_kind,
        marker_visible=jnp.asarray(marker_visible, bool),
        imu_valid=jnp.zeros((), bool) if imu is None else imu.valid,
        contact=planted,
        Ts_waist_seen=seen,
    )
    return new_state, out


_step_jit = jax.jit(_step, donate_argnums=())


def tracker_step(
    tracker: Tracker,
    state: TrackerState,
    markers: ArrayLike,
    marker_visible: ArrayLike,
    floor_normal_camera: ArrayLike,
    time: ArrayLike,
    imu_samples: ArrayLike | None = None,
    imu_mask: ArrayLike | None = None,
) -> tuple[TrackerState, TrackerFrame]:
    """One frame: markers (2, 3, 3) in the camera frame, their visibility (2, 3), the floor normal (3,)
    in the camera frame (NaN when unknown: the mount's is used) and the timestamp (seconds); for a
    tracker with IMU, the frame's IMU samples (`MAX_IMU_SAMPLES`, 8) and their mask (`llt_jax._imu.ImuPacker`
    packs them; None: no sample this frame).

    Returns the new state and this frame's `TrackerFrame`. Jitted; the shapes never change, so it
    compiles once per `Tracker`.
    """
    return _step_jit(
        tracker,
        state,
        *_canonical(markers, marker_visible, floor_normal_camera, time),
        *_imu_arguments(tracker, imu_samples, imu_mask),
    )


def _imu_arguments(tracker: Tracker, samples, mask) -> tuple:
    """The step's IMU arguments: none for a tracker without IMU; an empty array where none came."""
    if not tracker.imu:
        return ()
    if samples is None:
        return np.zeros((MAX_IMU_SAMPLES, 8), np.float32), np.zeros(MAX_IMU_SAMPLES, bool)
    samples, mask = np.asarray(samples, np.float32), np.asarray(mask, bool)
    if samples.shape != (MAX_IMU_SAMPLES, 8) or mask.shape != (MAX_IMU_SAMPLES,):
        raise ValueError(
            f"imu_samples must be ({MAX_IMU_SAMPLES}, 8) and imu_mask ({MAX_IMU_SAMPLES},) (ImuPacker.pack); "
            f"got {samples.shape} and {mask.shape}"
        )
    if mask.any() and not mask[: int(mask.sum())].all():
        raise ValueError(
            "imu_mask must mark the first rows (the samples in use come first, as ImuPacker packs)"
        )
    return samples, mask


def _canonical(markers, marker_visible, floor_normal_camera, time):
    """The step's per-frame arguments with fixed dtypes and no weak types, so that a Python float, a
    NumPy float64 or an int for `time` (and float64 markers) reach the compiled step as the same types."""

    def fixed(x, dtype):  # host data converted on the host (no conversion program to compile)
        return jnp.asarray(x, dtype) if isinstance(x, jax.Array) else np.asarray(x, dtype)

    return (
        fixed(markers, np.float32),
        fixed(marker_visible, bool),
        fixed(floor_normal_camera, np.float32),
        fixed(time, np.float32),
    )
