"""Sessions of poses: a simulated or motion-capture motion through the simulated waist camera, with its
ground truth and labels, in the session format of `llt_jax.session`.

The format itself (validation, load and atomic save, `FORMAT_VERSION`, the no-ground-truth keys, slicing,
the JSON helpers) is `llt_jax.session`'s; its names are re-exported here for the many callers that import
them from `training.data.session`. Public API of this module:

- `build_session(motion, rig, template, rng, smoothing_window=0, source=None, noise=None, imu=ImuConfig(),
  rest_until=None) -> dict`: a complete session dict from any Motion-like object (see
  `training.sim.observe.observe`), labels from `llt_jax.labels_from_trajectory` on the stored float32
  `T_world_waist`, and IMU samples of the camera's motion (`training.sim.imu.simulate_imu`; `imu=None`: none).
- `with_standing_start(motion, seconds)`: the motion with a still standing start.
- `session_stats(session) -> dict`: minutes per segment class and per-foot visibility fractions.
- `session_skeleton(session)`: the subject's leg chain.
"""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Mapping
from typing import Any

import numpy as np

from llt_jax import CameraRig
from llt_jax.metrics import SEGMENT_NAMES as SEGMENT_NAMES
from llt_jax.session import FORMAT_VERSION as FORMAT_VERSION
from llt_jax.session import IMU_KEYS as IMU_KEYS
from llt_jax.session import READABLE_VERSIONS as READABLE_VERSIONS
from llt_jax.session import has_imu as has_imu
from llt_jax.session import json_safe as json_safe
from llt_jax.session import load_session as load_session
from llt_jax.session import make_session
from llt_jax.session import save_session as save_session
from llt_jax.session import to_json as to_json
from llt_jax.session import validate_session as validate_session
from training.sim.imu import ImuConfig, simulate_imu
from training.sim.observe import ObservationNoise, PosesLike, observe

_DEFAULT_IMU = ImuConfig()


def build_session(
    motion: PosesLike,
    rig: CameraRig,
    template: np.ndarray,
    rng: np.random.Generator,
    smoothing_window: int = 0,
    source: Mapping[str, Any] | str | None = None,
    noise: ObservationNoise | None = None,
    imu: ImuConfig | None = _DEFAULT_IMU,
    rest_until: float | None = None,
) -> dict[str, np.ndarray]:
    """A complete, validated session dict (format 2) from poses: camera observation plus ground truth.

    Args:
      motion: `training.sim.simulator.Motion` or any object with `T_world_waist` (T, 4, 4), `T_world_foot`
        (T, 2, 4, 4), `legs_world` (T, 2, 3, 3) or None, `segment` (T,) int, `fps`, `subject` (dict).
      rig, template, rng, noise: as for `training.sim.observe.observe`.
      smoothing_window: 0 for raw-heading labels (the default); > 1 low-passes the heading over that many
        frames (about one gait cycle, e.g. 28 at 25 fps); `label_heading` records which.
      source: provenance (dict or JSON string), stored as JSON with `smoothing_window` added (and the IMU's
        settings and the standing start's length, where given).
      imu: the simulated IMU's rates and errors (`training.sim.imu.ImuConfig`); None for a session without
        IMU (a D435). Its noise is drawn from a generator spawned from `rng` after the observation, so the
        markers are the same with and without it.
      rest_until: the IMU reads at rest before this time (seconds; a standing start held in the poses).
    """
    obs = observe(motion, template, rig, rng, noise)
    fps = float(motion.fps)
    T_world_waist = np.asarray(motion.T_world_waist, np.float32)
    n = T_world_waist.shape[0]
    labels, valid = _labels(T_world_waist, fps, smoothing_window)
    provenance = json.loads(to_json(source)) if source is not None else {}
    if not isinstance(provenance, dict):
        provenance = {"source": provenance}
    provenance["smoothing_window"] = int(smoothing_window)
    if imu is not None:
        provenance["imu"] = dataclasses.asdict(imu)
    if rest_until is not None:
        provenance["standing_start_s"] = float(rest_until)
    timestamps = np.arange(n, dtype=np.float64) / fps
    truth = {
        "T_world_waist": T_world_waist,
        "T_world_foot": np.asarray(motion.T_world_foot, np.float32),
        "labels": labels,
        "label_valid": valid,
        "label_heading": np.asarray("smoothed" if smoothing_window > 1 else "raw"),
        "segment": np.asarray(motion.segment, np.int8),
        "subject": np.asarray(to_json(dict(motion.subject))),
    }
    legs_world = getattr(motion, "legs_world", None)
    if legs_world is not None:
        truth["legs_world"] = np.asarray(legs_world, np.float32)
    samples = None
    if imu is not None:
        imu_rng = np.random.default_rng(rng.integers(2**63))
        T_world_camera = T_world_waist.astype(np.float64) @ np.asarray(rig.T_waist_camera, np.float64)
        samples = simulate_imu(T_world_camera, timestamps, imu_rng, imu, rest_until=rest_until)
    session = make_session(
        fps=fps,
        timestamps=timestamps,
        markers=obs.markers,
        marker_visible=obs.marker_visible,
        floor_normal_camera=obs.floor_normal_camera,
        template=template,
        intrinsics=rig.intrinsics,
        image_size=rig.image_size,
        depth_range=rig.depth_range,
        T_waist_camera=rig.T_waist_camera,
        source=provenance,
        imu=samples,
        truth=truth,
    )
    validate_session(session, name="build_session")
    return session


def with_standing_start(motion: Any, seconds: float) -> tuple[Any, float]:
    """The motion (a simulator `Motion` or a `BvhMotion`) with `seconds` of its first pose held before it
    (segment "stand"), and the time (s) at which the motion itself starts: a wearer's still standing start,
    in which the tracker estimates the gyro's bias (`rest_until` of `build_session`)."""
    from llt_jax.metrics import STAND

    n = int(round(seconds * float(motion.fps)))
    if n <= 0:
        return motion, 0.0
    frames = np.asarray(motion.segment).shape[0]
    names = motion._fields if hasattr(motion, "_fields") else [f.name for f in dataclasses.fields(motion)]
    changes = {}
    for key in names:
        value = getattr(motion, key)
        if isinstance(value, np.ndarray) and value.ndim >= 1 and value.shape[0] == frames:
            changes[key] = np.concatenate([np.repeat(value[:1], n, axis=0), value], axis=0)
    changes["segment"] = np.concatenate([np.full(n, STAND, np.asarray(motion.segment).dtype), motion.segment])
    held = (
        motion._replace(**changes) if hasattr(motion, "_replace") else dataclasses.replace(motion, **changes)
    )
    return held, n / float(motion.fps)


_LABEL_BUCKET = 2048


def _labels(T_world_waist: np.ndarray, fps: float, smoothing_window: int) -> tuple[np.ndarray, np.ndarray]:
    """`labels` (T, 3) float32 and `label_valid` (T,) bool of the poses (T, 4, 4); the last frame has none."""
    import jax
    import jax.numpy as jnp

    from llt_jax import labels_from_trajectory

    # Labels of the stored float32 poses, computed in float64 and rounded once: integrating them back
    # then reproduces the stored trajectory up to that one rounding, however long the session.
    # The eager JAX ops compile once per length, so the poses are padded (with copies of the last pose)
    # to a multiple of _LABEL_BUCKET frames. That changes nothing: a raw label uses frames i and i + 1,
    # and the smoothed heading pads its edges with the end value anyway. The last real frame is reset.
    n = T_world_waist.shape[0]
    padded = np.concatenate([T_world_waist, np.repeat(T_world_waist[-1:], -n % _LABEL_BUCKET, axis=0)])
    with jax.enable_x64(True):
        labels, _ = labels_from_trajectory(
            jnp.asarray(padded.astype(np.float64)), 1.0 / fps, smoothing_window
        )
        labels = np.asarray(labels, np.float32)[:n].copy()
    labels[-1] = 0.0
    valid = np.ones(n, bool)
    valid[-1] = False
    return labels, valid


def session_stats(session: Mapping[str, np.ndarray]) -> dict[str, Any]:
    """Minutes per segment class and, per foot, the fraction of frames with 3, 2 and fewer markers visible."""
    fps = float(session["fps"])
    segment = np.asarray(session["segment"])
    counts = np.asarray(session["marker_visible"]).sum(axis=-1)  # (T, 2)
    n = max(counts.shape[0], 1)
    return {
        "frames": int(segment.shape[0]),
        "minutes": segment.shape[0] / fps / 60.0,
        "minutes_per_segment": {
            name: float(np.sum(segment == i) / fps / 60.0) for i, name in enumerate(SEGMENT_NAMES)
        },
        "visibility": {
            foot: {
                "3": float(np.sum(counts[:, f] == 3) / n),
                "2": float(np.sum(counts[:, f] == 2) / n),
                "fewer": float(np.sum(counts[:, f] < 2) / n),
            }
            for f, foot in enumerate(("left", "right"))
        },
    }


def session_skeleton(session: Mapping[str, np.ndarray]):
    """The subject's leg chain from the session's `subject` dimensions (the template body without them):
    the avatar that `llt track`, `llt live` and `llt evaluate` build for the session."""
    import kinematics as kin

    subject = json.loads(str(session.get("subject", "{}")) or "{}")
    return kin.skeleton_from_subject(subject) if subject else kin.template_skeleton()
