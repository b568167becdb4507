"""The streaming tracker: shoe markers in, the embodied avatar out, one jitted call per frame.

DESIGN.md's pipeline as a chain of stages (`llt_jax.stages`: each an `(init, update)` pair over its own
state). Per frame t with timestamp tau_t:

1. `Clock`: the real time step `dt = tau_t - tau_{t-1}`; `Floor`: the floor normal seen by the camera (the
   upright mount's where none is known); with an IMU, `ImuFusion`: gravity from the accelerometer replaces
   it where the IMU is valid (`llt_jax._imu`).
2. `FootFits`: both feet fitted (`fit_feet`) and their features (`features_from_fit`, floor frame); `Window`:
   pushed into a ring buffer of N slots at the model's rate (resampled where the data's rate differs). The
   buffer starts as N invisible slots, so a recording that begins with no feet in view needs no special
   case: the model masks them. A model with IMU inputs gets a second window of the IMU's summaries.
3. `Llt`: the LLT on the buffer; the last slot's output is this frame's `(v_fwd, v_left, theta)`. With an
   IMU, `ImuHeading`: the gyro's heading, and its rate as the turn to the next frame (`imu_turn`).
4. `Trunk`: the trunk moves by the previous frame's estimate over dt (`integrate_labels`); its heading
   follows the gyro's where there is one; roll and pitch from the floor normal, the standing waist height.
5. `Extrapolate`, `PlantFeet`, `LegIk`: the feet in the waist frame (a lost foot extrapolated), a foot in
   contact with the floor held in the world where it touched down (`plant_feet`, the default), leg IK
   warm-started from the previous frame's angles.

`TrackerState` is a pytree; `tracker_step` is one jitted call with no host round trip and no
recompilation from frame to frame. `track_batch` (`llt_jax._batch`) runs the same stages over a whole
recording at once (`stages.run_batch`), and gives the same trajectory as stepping frame by frame
(tests/test_tracker.py).
"""

from __future__ import annotations

import dataclasses
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax import Array
from jax.typing import ArrayLike

import kinematics as kin

from ._imu import MAX_IMU_SAMPLES
from .stages import ImuFusion, Llt, Stage, Trunk, run_step
from .stages._base import check_names, find, init_states
from .stages._imu import imu_valid


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Tracker:
    """Everything constant over a recording: the chain of stages (the model, the shoe template, the mount,
    the sensors) and the body.

    Build it with `make_tracker`. It is a pytree (the model function and sizes are static), so it can be
    passed to jitted functions; one `Tracker` compiles `tracker_step` once.
    """

    stages: tuple[Stage, ...]
    """The per-frame pipeline in order (`llt_jax.stages`)."""
    skeleton: kin.Skeleton
    """The leg chain (the avatar's forward kinematics)."""
    Ts_neutral: Array
    """Shape: (2, 4, 4). Foot frames of the neutral stance in the waist frame (where lost feet settle)."""
    fps: Array
    """Shape: (). The data's nominal frame rate."""

    def stage(self, name: str) -> Stage | None:
        """The stage called `name`, None where the chain has none."""
        i = find(self.stages, name)
        return None if i is None else self.stages[i]

    def insert(self, new: Stage, *, after: str | None = None, before: str | None = None) -> Tracker:
        """This tracker with `new` inserted after (or before) the stage of that name: a sensor or a
        correction is one stage, in one module, and no other module changes."""
        if (after is None) == (before is None):
            raise ValueError("give exactly one of after= or before=")
        i = find(self.stages, after or before)
        if i is None:
            raise ValueError(f"no stage {after or before!r} in {[s.name for s in self.stages]}")
        i += after is not None
        stages = (*self.stages[:i], new, *self.stages[i:])
        check_names(stages)
        return dataclasses.replace(self, stages=stages)

    def replace(self, new: Stage) -> Tracker:
        """This tracker with the stage of `new`'s name replaced by `new` (another model, other settings)."""
        i = find(self.stages, new.name)
        if i is None:
            raise ValueError(f"no stage {new.name!r} to replace in {[s.name for s in self.stages]}")
        return dataclasses.replace(self, stages=(*self.stages[:i], new, *self.stages[i + 1 :]))

    def without(self, *names: str) -> Tracker:
        """This tracker without the named stages (their outputs take their defaults: see `TrackerFrame`)."""
        return dataclasses.replace(self, stages=tuple(s for s in self.stages if s.name not in names))

    # What callers read of the stages.
    @property
    def imu(self) -> bool:
        """The step takes IMU samples and fuses them (an `ImuFusion` stage)."""
        return any(isinstance(s, ImuFusion) for s in self.stages)

    @property
    def template(self) -> Array:
        """Shape: (2, 3, 3). Marker positions in each foot's frame (standing calibration)."""
        return self.stage("fits").template

    @property
    def T_waist_camera(self) -> Array:
        """Shape: (4, 4). The camera mount."""
        return self.stage("floor").T_waist_camera

    @property
    def waist_height(self) -> Array:
        """Shape: (). Height of the waist above the floor when standing (metres)."""
        return self._one(Trunk).waist_height

    @property
    def model_fps(self) -> Array:
        """Shape: (). The rate the model's window runs at: its turn per window slot times this is rad/s."""
        return self._one(Llt).model_fps

    @property
    def window(self) -> int:
        return self._one(Llt).window

    @property
    def upsample(self) -> int:
        """p of `resampling`: the window gets p slots at the model's rate for every q frames of data."""
        return self.stage("window").upsample

    @property
    def downsample(self) -> int:
        """q of `resampling`."""
        return self.stage("window").downsample

    def _one(self, kind: type) -> Any:
        found = [s for s in self.stages if isinstance(s, kind)]
        if len(found) != 1:
            raise ValueError(f"this tracker has {len(found)} {kind.__name__} stages, not one")
        return found[0]


class TrackerState(NamedTuple):
    """What the tracker carries from one frame to the next: each stage's state, by stage name (a pytree
    of fixed shapes)."""

    stages: dict[str, Any]

    @property
    def frames(self) -> Array:
        """Shape: () int32. Frames processed."""
        return self.stages["clock"].frames


class TrackerFrame(NamedTuple):
    """One frame of the tracker's output (leading time axis from `track_batch`)."""

    time: Array
    """Shape: (). Timestamp (seconds)."""
    labels: Array
    """Shape: (3,). The model's estimate for this frame: (v_fwd, v_left) m/s and theta (radians per frame)."""
    angular_speed: Array
    """Shape: (). The turn rate to the next frame, rad/s (theta * model_fps, or the gyro's)."""
    T_world_waist: Array
    """Shape: (4, 4). The trunk in the world (z up, x = initial heading)."""
    Ts_waist_foot: Array
    """Shape: (2, 4, 4). The IK targets: fitted foot poses where seen, extrapolated where not, a planted
    foot's moved to where it is held (`Ts_waist_seen` has them before that). The neutral stance for a
    tracker without leg stages."""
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
    tracker without the `PlantFeet` stage)."""
    Ts_waist_seen: Array | None = None
    """Shape: (2, 4, 4). The feet as fitted (where seen) or extrapolated, before a planted foot is held:
    what the camera view draws over the markers."""


def frame_of(tracker: Tracker, signals: dict[str, Any]) -> TrackerFrame:
    """The `TrackerFrame` of a frame's (or a batch's) signals; what a leg stage would write takes its
    default where the tracker has none."""
    lead = signals["time"].shape
    targets = signals.get("targets", jnp.broadcast_to(tracker.Ts_neutral, (*lead, 2, 4, 4)))
    q0 = jnp.asarray(tracker.skeleton.q_neutral, jnp.float32)
    q = signals.get("q", jnp.broadcast_to(q0, (*lead, *q0.shape)))
    T_world_waist = signals["T_world_waist"]
    return TrackerFrame(
        time=signals["time"],
        labels=signals["labels"],
        angular_speed=signals["omega"],
        T_world_waist=T_world_waist,
        Ts_waist_foot=targets,
        Ts_world_foot=T_world_waist[..., None, :, :] @ kin.foot_poses(tracker.skeleton, q),
        q=q,
        fit_kind=signals["fit_kind"],
        marker_visible=signals["marker_visible"],
        imu_valid=imu_valid(signals, lead),
        contact=signals.get("contact", jnp.zeros((*lead, 2), bool)),
        Ts_waist_seen=signals.get("seen", targets),
    )


def init_state(tracker: Tracker, device: jax.Device | None = None) -> TrackerState:
    """The state before the first frame: an empty (invisible) window, the trunk at the origin facing +x.

    The arrays are committed to `device` (default: the first device), as the step's outputs are, so that
    the second frame does not compile the step again."""
    states = dict(zip((s.name for s in tracker.stages), init_states(tracker.stages), strict=True))
    return jax.device_put(TrackerState(states), jax.devices()[0] if device is None else device)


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
    signals = {
        "markers": markers,
        "marker_visible": jnp.asarray(marker_visible, bool),
        "floor_normal_camera": floor_normal_camera,
        "time": jnp.asarray(time, jnp.float32),
    }
    if imu_samples is not None:
        signals["imu_samples"], signals["imu_mask"] = imu_samples, imu_mask
    states, signals = run_step(tracker.stages, [state.stages[s.name] for s in tracker.stages], signals)
    new = TrackerState(dict(zip((s.name for s in tracker.stages), states, strict=True)))
    return new, frame_of(tracker, signals)


_step_jit = jax.jit(_step)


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
    tracker with IMU, the frame's IMU samples (`MAX_IMU_SAMPLES`, 8) and their mask (`llt_jax.ImuPacker`
    packs them; None: no sample this frame).

    Returns the new state and this frame's `TrackerFrame`. Jitted; the shapes never change, so it
    compiles once per `Tracker`.
    """
    return _step_jit(
        tracker,
        state,
        *canonical(markers, marker_visible, floor_normal_camera, time),
        *imu_arguments(tracker, imu_samples, imu_mask),
    )


def imu_arguments(tracker: Tracker, samples, mask) -> tuple:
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


def canonical(markers, marker_visible, floor_normal_camera, time):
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


def check_frame(markers, marker_visible, floor_normal_camera):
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
