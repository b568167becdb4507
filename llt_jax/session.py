"""The session format: one recording (simulated, from motion capture, from an RGB-D recording or a live
run) as a validated `.npz`, which recordings, live runs, the tracker and the trainer all speak.

NumPy only (no JAX), loaded on first use (`llt_jax.session`). Format version 2 (DESIGN.md, "Data
contracts"); version 1 files (no IMU) still load. T frames, K IMU samples:

| key | shape, dtype |
|---|---|
| format_version | () int32, = 2 (1 is read too) |
| fps | () float32 |
| timestamps | (T,) float64, seconds |
| markers | (T, 2, 3, 3) float32, camera frame, zeros where invisible |
| marker_visible | (T, 2, 3) bool |
| template | (2, 3, 3) float32, marker positions in each foot frame |
| floor_normal_camera | (T, 3) float32, unit up vector in the camera frame |
| intrinsics | (4,) float32 fx, fy, cx, cy |
| image_size | (2,) int32 width, height |
| depth_range | (2,) float32 metres |
| T_waist_camera | (4, 4) float32 |
| T_world_waist | (T, 4, 4) float32 |
| T_world_foot | (T, 2, 4, 4) float32 |
| labels | (T, 3) float32 (v_fwd, v_left, theta) |
| label_valid | (T,) bool |
| label_heading | () str, "raw" or "smoothed" |
| segment | (T,) int8, 0 stand, 1 straight, 2 turn left, 3 turn right, 4 other |
| subject | () str, JSON |
| source | () str, JSON provenance |
| legs_world (optional) | (T, 2, 3, 3) float32, hip, knee, ankle per leg |
| imu_time (optional, version 2) | (K,) float64 seconds, the frames' clock, non-decreasing |
| gyro, accel (with imu_time) | (K, 3) float32, rad/s and m/s² in the IMU frame (at rest accel is +9.81 up) |
| T_camera_imu (with imu_time) | (4, 4) float32, the IMU's pose in the camera frame |

Other extra keys are kept as they are. Public API:

- `save_session(path, arrays) -> pathlib.Path`: validates, then writes atomically (temporary file in
  the same folder, then `os.replace`). Byte-identical output for identical arrays (fixed zip times).
- `load_session(path) -> dict[str, np.ndarray]`: `np.load(allow_pickle=False)`, then validation.
- `validate_session(arrays, name="<session>") -> None`: raises ValueError naming `name` and the key.
- `make_session(...) -> dict`: the one builder of a session dict (`llt markers`, `llt live`, and
  `training.data.session.build_session` for simulated and motion-capture poses): the keys a real
  recording cannot know from `no_truth(n)` unless ground truth gives them.
- `imu_arrays(parts, T_camera_imu)`: the IMU keys from the frames' `ImuSamples`.
- `session_window(session, start_s, seconds)`, `first_frames(session, n)`: a session cut in time (its
  IMU samples too).
- `has_imu(session)`, `json_safe(value)`, `to_json(value)`.

Sessions of simulated or motion-capture poses (ground truth and labels) are built by
`training.data.session.build_session`.
"""

from __future__ import annotations

import json
import os
import pathlib
import zipfile
from collections.abc import Iterable, Mapping
from typing import Any

import numpy as np

from kinematics import atomic_write

from ._metrics import OTHER, SEGMENT_NAMES

FORMAT_VERSION = 2
READABLE_VERSIONS = (1, 2)
IMU_KEYS = ("imu_time", "gyro", "accel", "T_camera_imu")
NO_TRUTH_KEYS = (
    "T_world_waist",
    "T_world_foot",
    "labels",
    "label_valid",
    "label_heading",
    "segment",
    "subject",
)
"""The keys a real recording cannot know (`no_truth`)."""

# key -> (shape with "T" for the frame count, dtype kind). Strings are 0-d unicode arrays.
_SPEC: dict[str, tuple[tuple[int | str, ...], str]] = {
    "format_version": ((), "int32"),
    "fps": ((), "float32"),
    "timestamps": (("T",), "float64"),
    "markers": (("T", 2, 3, 3), "float32"),
    "marker_visible": (("T", 2, 3), "bool"),
    "template": ((2, 3, 3), "float32"),
    "floor_normal_camera": (("T", 3), "float32"),
    "intrinsics": ((4,), "float32"),
    "image_size": ((2,), "int32"),
    "depth_range": ((2,), "float32"),
    "T_waist_camera": ((4, 4), "float32"),
    "T_world_waist": (("T", 4, 4), "float32"),
    "T_world_foot": (("T", 2, 4, 4), "float32"),
    "labels": (("T", 3), "float32"),
    "label_valid": (("T",), "bool"),
    "label_heading": ((), "str"),
    "segment": (("T",), "int8"),
    "subject": ((), "str"),
    "source": ((), "str"),
}
_OPTIONAL: dict[str, tuple[tuple[int | str, ...], str]] = {
    "legs_world": (("T", 2, 3, 3), "float32"),
}


def _check_key(
    name: str, key: str, value: np.ndarray, shape: tuple[int | str, ...], dtype: str, n: int
) -> None:
    expected = tuple(n if s == "T" else s for s in shape)
    if dtype == "str":
        if value.dtype.kind != "U" or value.shape != ():
            raise ValueError(
                f"{name}: key '{key}' must be a 0-d string, got dtype {value.dtype} shape {value.shape}"
            )
        return
    if value.dtype != np.dtype(dtype):
        raise ValueError(f"{name}: key '{key}' has dtype {value.dtype}, expected {dtype}")
    if value.shape != expected:
        shown = "(" + ", ".join(str(s) for s in shape) + ")"
        raise ValueError(f"{name}: key '{key}' has shape {value.shape}, expected {shown} = {expected}")


def validate_session(arrays: Mapping[str, Any], name: str = "<session>") -> None:
    """Check keys, shapes, dtypes, version and basic content; raise ValueError naming `name` and the key."""
    if "format_version" not in arrays:
        raise ValueError(f"{name}: missing key 'format_version'")
    version = np.asarray(arrays["format_version"])
    if version.shape != () or version.dtype.kind not in "iu" or int(version) not in READABLE_VERSIONS:
        raise ValueError(
            f"{name}: key 'format_version' is {version!r}; this version of llt-jax reads formats "
            f"{', '.join(map(str, READABLE_VERSIONS))}"
        )
    missing = [k for k in _SPEC if k not in arrays]
    if missing:
        raise ValueError(
            f"{name}: missing key '{missing[0]}'" + (f" (and {missing[1:]})" if len(missing) > 1 else "")
        )
    timestamps = np.asarray(arrays["timestamps"])
    if timestamps.ndim != 1:
        raise ValueError(f"{name}: key 'timestamps' must be 1-d (T,), got shape {timestamps.shape}")
    n = timestamps.shape[0]
    for key, (shape, dtype) in _SPEC.items():
        _check_key(name, key, np.asarray(arrays[key]), shape, dtype, n)
    for key, (shape, dtype) in _OPTIONAL.items():
        if key in arrays:
            _check_key(name, key, np.asarray(arrays[key]), shape, dtype, n)
    _check_imu(arrays, name, int(version))
    if not float(arrays["fps"]) > 0:
        raise ValueError(f"{name}: key 'fps' must be positive, got {arrays['fps']}")
    if n > 1 and not np.all(np.diff(timestamps) > 0):
        raise ValueError(f"{name}: key 'timestamps' must increase strictly")
    heading = str(arrays["label_heading"])
    if heading not in ("raw", "smoothed"):
        raise ValueError(f"{name}: key 'label_heading' is {heading!r}, expected 'raw' or 'smoothed'")
    segment = np.asarray(arrays["segment"])
    if n and (segment.min() < 0 or segment.max() >= len(SEGMENT_NAMES)):
        raise ValueError(f"{name}: key 'segment' has values outside 0..{len(SEGMENT_NAMES) - 1}")
    for key in ("subject", "source"):
        try:
            json.loads(str(arrays[key]))
        except json.JSONDecodeError as err:
            raise ValueError(f"{name}: key '{key}' is not valid JSON ({err})") from None
    for key in (
        "markers",
        "floor_normal_camera",
        "T_world_waist",
        "T_world_foot",
        "labels",
        "template",
        "T_waist_camera",
        "intrinsics",
        "depth_range",
    ):
        if not np.all(np.isfinite(np.asarray(arrays[key]))):
            raise ValueError(f"{name}: key '{key}' contains NaN or infinite values")


def has_imu(session: Mapping[str, Any]) -> bool:
    """Whether the session carries IMU samples (`imu_time`, `gyro`, `accel`, `T_camera_imu`)."""
    return "imu_time" in session


def _check_imu(arrays: Mapping[str, Any], name: str, version: int) -> None:
    present = [k for k in IMU_KEYS if k in arrays]
    if not present:
        return
    if version < 2:
        raise ValueError(f"{name}: key '{present[0]}' needs format_version 2 (the file says {version})")
    if len(present) != len(IMU_KEYS):
        missing = [k for k in IMU_KEYS if k not in arrays]
        raise ValueError(f"{name}: key '{missing[0]}' is missing (IMU keys come together: {IMU_KEYS})")
    imu_time = np.asarray(arrays["imu_time"])
    if imu_time.ndim != 1:
        raise ValueError(f"{name}: key 'imu_time' must be 1-d (K,), got shape {imu_time.shape}")
    k = imu_time.shape[0]
    for key, shape, dtype in (
        ("imu_time", (k,), "float64"),
        ("gyro", (k, 3), "float32"),
        ("accel", (k, 3), "float32"),
        ("T_camera_imu", (4, 4), "float32"),
    ):
        _check_key(name, key, np.asarray(arrays[key]), shape, dtype, k)
        if not np.all(np.isfinite(np.asarray(arrays[key]))):
            raise ValueError(f"{name}: key '{key}' contains NaN or infinite values")
    if k > 1 and np.any(np.diff(imu_time) < 0):
        bad = int(np.flatnonzero(np.diff(imu_time) < 0)[0]) + 1
        raise ValueError(f"{name}: key 'imu_time' goes backwards at sample {bad}")
    T = np.asarray(arrays["T_camera_imu"], np.float64)
    R = T[:3, :3]
    if (
        np.abs(R.T @ R - np.eye(3)).max() > 1e-3
        or np.linalg.det(R) < 0
        or np.abs(T[3] - [0, 0, 0, 1]).max() > 1e-6
    ):
        raise ValueError(f"{name}: key 'T_camera_imu' is not a rigid transform (a rotation, a translation)")


def save_session(path: str | os.PathLike, arrays: Mapping[str, Any]) -> pathlib.Path:
    """Validate `arrays` and write them to `path` (.npz) atomically: a temporary file, then `os.replace`.

    The zip members carry a fixed timestamp, so the same arrays always give the same bytes.
    Returns the path written.
    """
    path = pathlib.Path(path)
    validate_session(arrays, name=str(path))
    with atomic_write(path, "wb") as fh, zipfile.ZipFile(fh, "w", compression=zipfile.ZIP_DEFLATED) as zf:
        for key in sorted(arrays):
            info = zipfile.ZipInfo(f"{key}.npy", date_time=(1980, 1, 1, 0, 0, 0))
            info.compress_type = zipfile.ZIP_DEFLATED
            with zf.open(info, "w", force_zip64=True) as member:
                np.lib.format.write_array(member, np.asarray(arrays[key]), allow_pickle=False)
    return path


def load_session(path: str | os.PathLike) -> dict[str, np.ndarray]:
    """Read and validate a session file. Raises FileNotFoundError or ValueError naming the file and key."""
    path = pathlib.Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such session file")
    if not zipfile.is_zipfile(path):
        raise ValueError(f"{path}: not a .npz session file (not a zip archive)")
    try:
        with np.load(path, allow_pickle=False) as data:
            arrays = {key: data[key] for key in data.files}
    except ValueError as err:  # object arrays need pickle
        raise ValueError(f"{path}: cannot be read without pickle ({err})") from None
    except (zipfile.BadZipFile, OSError, EOFError) as err:
        raise ValueError(f"{path}: not a readable .npz session file ({err})") from None
    validate_session(arrays, name=str(path))
    return arrays


def _json_default(value: Any) -> Any:
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    raise TypeError(f"not JSON serialisable: {type(value).__name__}")


def json_safe(value: Any) -> Any:
    """`value` with every non-finite float (NaN: a figure resting on no frames; infinity) as None, so that
    `json.dumps(..., allow_nan=False)` writes standard JSON (null), which every parser (Unity's too) reads."""
    if isinstance(value, float):
        return value if np.isfinite(value) else None
    if isinstance(value, dict):
        return {k: json_safe(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [json_safe(v) for v in value]
    return value


def to_json(value: Any) -> str:
    """Compact, key-sorted JSON (numpy scalars and arrays allowed), as stored in `subject` and `source`."""
    if isinstance(value, str):
        json.loads(value)  # already JSON: keep it, but it must parse
        return value
    return json.dumps(value, sort_keys=True, default=_json_default)


def no_truth(n: int) -> dict[str, np.ndarray]:
    """The session keys of `n` frames that a real recording cannot know (`NO_TRUTH_KEYS`): identity poses,
    no valid labels (`label_valid` all False), the segment "other" and no subject."""
    return {
        "T_world_waist": np.tile(np.eye(4, dtype=np.float32), (n, 1, 1)),
        "T_world_foot": np.tile(np.eye(4, dtype=np.float32), (n, 2, 1, 1)),
        "labels": np.zeros((n, 3), np.float32),
        "label_valid": np.zeros(n, bool),
        "label_heading": np.asarray("raw"),
        "segment": np.full(n, OTHER, np.int8),
        "subject": np.asarray("{}"),
    }


def imu_arrays(parts: Iterable[Any], T_camera_imu: np.ndarray | None) -> dict[str, np.ndarray]:
    """The session's IMU keys from the frames' `ImuSamples` (in time order) and the IMU's pose; none where
    the recording has no IMU (`T_camera_imu` None) or no sample came."""
    parts = list(parts)
    if T_camera_imu is None or not parts:
        return {}
    return {
        "imu_time": np.concatenate([np.asarray(p.time, np.float64) for p in parts]),
        "gyro": np.concatenate([np.asarray(p.gyro, np.float32).reshape(-1, 3) for p in parts]),
        "accel": np.concatenate([np.asarray(p.accel, np.float32).reshape(-1, 3) for p in parts]),
        "T_camera_imu": np.asarray(T_camera_imu, np.float32),
    }


def make_session(
    *,
    fps: float,
    timestamps: np.ndarray,
    markers: np.ndarray,
    marker_visible: np.ndarray,
    floor_normal_camera: np.ndarray,
    template: np.ndarray,
    intrinsics: np.ndarray,
    image_size: tuple[int, int] | np.ndarray,
    depth_range: tuple[float, float] | np.ndarray,
    T_waist_camera: np.ndarray,
    source: Mapping[str, Any] | str,
    imu: Mapping[str, np.ndarray] | None = None,
    truth: Mapping[str, np.ndarray] | None = None,
) -> dict[str, np.ndarray]:
    """The session (format `FORMAT_VERSION`) of what a camera saw: frames the vision front end tracked (a
    recording through `llt markers`, a live run) or the simulated camera's view of poses (`build_session`,
    with their ground truth). Shapes: T frames, `markers` (T, 2, 3, 3), `marker_visible` (T, 2, 3),
    `floor_normal_camera` (T, 3), `template` (2, 3, 3); cast to the format's dtypes here.

    `imu`: the IMU keys (`imu_arrays`, or simulated), or None. `truth`: the ground truth where known (any
    of `NO_TRUTH_KEYS` and `legs_world`, already cut to the T frames); the keys it lacks are `no_truth`'s.
    `source`: provenance (a dict or JSON). Not validated here: `save_session` validates."""
    timestamps = np.asarray(timestamps, np.float64)
    n = timestamps.shape[0]
    session: dict[str, np.ndarray] = {
        "format_version": np.asarray(FORMAT_VERSION, np.int32),
        "fps": np.asarray(fps, np.float32),
        "timestamps": timestamps,
        "markers": np.asarray(markers, np.float32).reshape(n, 2, 3, 3),
        "marker_visible": np.asarray(marker_visible, bool).reshape(n, 2, 3),
        "template": np.asarray(template, np.float32),
        "floor_normal_camera": np.asarray(floor_normal_camera, np.float32).reshape(n, 3),
        "intrinsics": np.asarray(intrinsics, np.float32),
        "image_size": np.asarray(image_size, np.int32),
        "depth_range": np.asarray(depth_range, np.float32),
        "T_waist_camera": np.asarray(T_waist_camera, np.float32),
        **no_truth(n),
        **dict(truth or {}),
        **dict(imu or {}),
        "source": np.asarray(to_json(source)),
    }
    return session


def session_window(session: Mapping[str, np.ndarray], start_s: float = 0.0, seconds: float | None = None):
    """The frames of `session` from `start_s` for `seconds` (all when None), other keys unchanged; the IMU
    samples after the frame before the window, up to its last frame."""
    t = np.asarray(session["timestamps"])
    t0 = t[0] + start_s
    keep = (t >= t0 - 1e-9) & (True if seconds is None else t < t0 + seconds - 1e-9)
    if not keep.any():
        raise ValueError(f"no frames between {start_s} s and {start_s + (seconds or 0)} s of the session")
    return _frames(session, keep)


def first_frames(session: Mapping[str, np.ndarray], n: int) -> dict[str, np.ndarray]:
    """The session's first `n` frames (what an interrupted run tracked), their IMU samples too."""
    total = len(session["timestamps"])
    if not 0 < n <= total:
        raise ValueError(f"first_frames: n must be 1-{total} (the session's frames), got {n}")
    return _frames(session, np.arange(total) < n)


_IMU_SAMPLE_KEYS = ("imu_time", "gyro", "accel")

# session keys that are not per frame (some could have a first axis equal to T by chance)
_STATIC_KEYS = frozenset(
    {
        "format_version",
        "fps",
        "template",
        "intrinsics",
        "image_size",
        "depth_range",
        "T_waist_camera",
        "T_camera_imu",
    }
)


def _frames(session: Mapping[str, np.ndarray], keep: np.ndarray) -> dict[str, np.ndarray]:
    t = np.asarray(session["timestamps"])
    n = len(t)
    out = {
        k: (v[keep] if k not in _STATIC_KEYS and v.ndim and v.shape[0] == n else v)
        for k, v in session.items()
        if k not in _IMU_SAMPLE_KEYS
    }
    if "imu_time" in session:
        idx = np.flatnonzero(keep)
        before = t[idx[0] - 1] if idx[0] > 0 else -np.inf
        imu_time = np.asarray(session["imu_time"])
        inside = (imu_time > before) & (imu_time <= t[idx[-1]])
        out.update({k: np.asarray(session[k])[inside] for k in _IMU_SAMPLE_KEYS})
    return out
