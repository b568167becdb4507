"""The wearer's profile: what a calibration learnt about one person's rig, written once and reused.

A profile is a small JSON file (`--profile me.json` of `llt markers` and `llt track`):

```json
{
  "format": "llt-profile", "version": 1,
  "template": [[[x, y, z], ...3 markers], ...2 feet],   // metres, in each foot's frame
  "mount": "85,0.35,-90",                               // PITCH_DEG,FORWARD_M,ROLL_DEG (llt_jax.Mount)
  "subject": {"leg_length": 0.8, "thigh_length": ..., "shank_length": ..., "hip_width": ...,
              "foot_length": ...},                     // metres; "ankle_height" optional (kinematics.skeleton_from_subject)
  "calibration": {"kind": "standing, first 30 frames", "recording": "walk.bag", "date": "..."},
  "floor": {"normal_camera": [x, y, z], "camera_height_m": 0.93},  // optional: the standing floor
  "body_height_m": 1.72                                  // optional: given (--height) or measured
}
```

`llt live` makes profiles with its guided calibration: the floor seen while standing gives the camera's
pitch (the mount) and its height above the floor, and that height the leg lengths and body height where
no `--height` is given. The optional keys record what was measured; a profile without them loads too.

The first run with a profile that does not exist yet calibrates as usual (the standing frames, or walking
frames where a marker was hidden while standing), then writes the profile; every later run skips the
calibration and takes the template, the mount and the leg lengths from it. Edit `subject` (or give
`--height` when the profile is made) to fit the avatar's legs to the wearer. Writes are atomic.
"""

from __future__ import annotations

import dataclasses
import datetime
import json
import math
import os
import pathlib
from collections.abc import Mapping
from typing import Any

import numpy as np

import llt_jax as L
from kinematics import atomic_write
from llt_jax.markers import MARKERS_SHAPE, shape_text

FORMAT = "llt-profile"
VERSION = 1
SUBJECT_KEYS = ("leg_length", "thigh_length", "shank_length", "hip_width", "foot_length", "ankle_height")
_THIGH_FRACTION = 0.49  # of the leg (hip to ankle); the template body's proportions
_LEG_PER_HEIGHT = 0.475  # leg length / body height (Drillis & Contini), as training.data.bvh.motion
_TEMPLATE_SHAPE = shape_text(*MARKERS_SHAPE)  # "(2, 3, 3)", for the messages


@dataclasses.dataclass(frozen=True)
class Profile:
    template: np.ndarray
    """Shape: (2, 3, 3): marker positions in each foot's frame (m)."""
    mount: str
    """The camera mount, `llt_jax.Mount.parse` text."""
    subject: dict[str, float]
    """Leg lengths (m): `SUBJECT_KEYS`."""
    calibration: dict[str, Any]
    """Where the template came from (kind, recording, date)."""
    floor: dict[str, Any] | None = None
    """The standing floor, where measured: `normal_camera` (3,) up in the camera frame and
    `camera_height_m`, the camera's height above it (None where not measured)."""
    body_height_m: float | None = None
    """The wearer's height (metres), given or measured; None where unknown."""


def subject_for_height(height: float | None) -> dict[str, float]:
    """Leg lengths of a wearer `height` metres tall from average proportions; the template body's where
    `height` is None. (`ankle_height` may be added by hand; it follows the leg length otherwise.)"""
    import kinematics as kin

    dims = kin.BodyDims()
    if height is not None:
        if not (math.isfinite(height) and 1.0 <= height <= 2.5):
            raise ValueError(f"--height must be the wearer's height in metres (1.0-2.5), got {height}")
        scale = _LEG_PER_HEIGHT * height / dims.leg_length
        dims = kin.BodyDims(*(float(v) * scale for v in dims))
    leg = float(dims.leg_length)
    thigh = _THIGH_FRACTION * leg
    return {
        "leg_length": leg,
        "thigh_length": thigh,
        "shank_length": leg - thigh,
        "hip_width": float(dims.hip_width),
        "foot_length": float(dims.foot_length),
    }


def _fail(path: pathlib.Path, what: str) -> ValueError:
    return ValueError(f"{path}: not a usable llt profile: {what}")


def load_profile(path: str | os.PathLike) -> Profile:
    """Read and check a profile. Raises FileNotFoundError, or ValueError naming the file and the key."""
    path = pathlib.Path(path)
    try:
        data = json.loads(path.read_text())
    except FileNotFoundError:
        raise FileNotFoundError(f"{path}: no such profile") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as err:
        raise _fail(path, f"not JSON ({err})") from None
    if not isinstance(data, dict) or data.get("format") != FORMAT:
        raise _fail(path, f"'format' must be {FORMAT!r}")
    if data.get("version") != VERSION:
        raise _fail(path, f"version {data.get('version')!r}; this llt reads version {VERSION}")
    for key in ("template", "mount", "subject"):
        if key not in data:
            raise _fail(path, f"key {key!r} missing")
    try:
        template = np.asarray(data["template"], np.float64)
    except (TypeError, ValueError):
        raise _fail(path, f"'template' must be numbers of shape {_TEMPLATE_SHAPE}") from None
    if template.shape != MARKERS_SHAPE:
        raise _fail(
            path, f"'template' must have shape {_TEMPLATE_SHAPE} (feet, markers, xyz), got {template.shape}"
        )
    if not np.all(np.isfinite(template)):
        raise _fail(path, "'template' holds a value that is not finite")
    if np.abs(template).max() > 0.5:
        raise _fail(path, "'template' has a marker over 0.5 m from its foot (it is in metres)")
    try:
        L.Mount.parse(str(data["mount"]), what="'mount'")
    except ValueError as err:
        raise _fail(path, str(err)) from None
    subject = data["subject"]
    if not isinstance(subject, dict):
        raise _fail(path, "'subject' must be an object of leg lengths in metres")
    for key, value in subject.items():
        if key not in SUBJECT_KEYS:
            raise _fail(path, f"'subject' has unknown key {key!r} (known: {', '.join(SUBJECT_KEYS)})")
        if not (isinstance(value, int | float) and math.isfinite(value) and 0.0 < value < 2.0):
            raise _fail(path, f"'subject.{key}' must be a positive length in metres, got {value!r}")
    calibration = data.get("calibration", {})
    floor = data.get("floor")
    if floor is not None:
        try:
            normal = np.asarray(floor["normal_camera"], np.float64)
            height = floor.get("camera_height_m")
            ok = normal.shape == (3,) and np.all(np.isfinite(normal)) and np.linalg.norm(normal) > 0.5
            ok = ok and (height is None or (isinstance(height, int | float) and 0.2 < height < 2.5))
        except (TypeError, KeyError, ValueError, AttributeError):
            ok = False
        if not ok:
            raise _fail(
                path, '\'floor\' must be {"normal_camera": [x, y, z], "camera_height_m": metres (0.2-2.5)}'
            )
        floor = {"normal_camera": normal.tolist(), "camera_height_m": height}
    body = data.get("body_height_m")
    if body is not None and not (isinstance(body, int | float) and 1.0 <= body <= 2.5):
        raise _fail(path, f"'body_height_m' must be the wearer's height in metres (1.0-2.5), got {body!r}")
    return Profile(
        template.astype(np.float32), str(data["mount"]), dict(subject), dict(calibration), floor, body
    )


def save_profile(path: str | os.PathLike, profile: Profile) -> pathlib.Path:
    """Write the profile atomically (a temporary file in the same folder, then a rename), mode from the
    umask."""
    path = pathlib.Path(path)
    data = {
        "format": FORMAT,
        "version": VERSION,
        "template": np.round(np.asarray(profile.template, np.float64), 6).tolist(),
        "mount": profile.mount,
        "subject": {k: round(float(v), 6) for k, v in profile.subject.items()},
        "calibration": profile.calibration,
    }
    if profile.floor is not None:
        height = profile.floor.get("camera_height_m")
        data["floor"] = {
            "normal_camera": np.round(np.asarray(profile.floor["normal_camera"], np.float64), 6).tolist(),
            "camera_height_m": None if height is None else round(float(height), 4),
        }
    if profile.body_height_m is not None:
        data["body_height_m"] = round(float(profile.body_height_m), 3)
    with atomic_write(path) as f:
        json.dump(data, f, indent=1)
        f.write("\n")
    return path


def make_profile(
    template: np.ndarray, mount: str | None, height: float | None, calibration: Mapping[str, Any]
) -> Profile:
    """A new profile from a calibration: the template, the mount text (the default rig's when None) and
    leg lengths for `height` (`subject_for_height`)."""
    mount = mount or L.DEFAULT_MOUNT.text()
    L.Mount.parse(mount)
    info = {**calibration, "date": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds")}
    return Profile(np.asarray(template, np.float32), mount, subject_for_height(height), info)


def apply_profile(session: dict[str, np.ndarray], profile: Profile) -> None:
    """Put the profile's mount and leg lengths into a session from a real recording (one that knows
    neither), and record it in the session's `source`; the template is the calibration's business
    (`llt markers --profile`)."""
    session["T_waist_camera"] = L.Mount.parse(profile.mount).transform().astype(np.float32)
    session["subject"] = np.asarray(json.dumps(profile.subject, sort_keys=True))
    source = json.loads(str(session.get("source", "{}")) or "{}")
    source["profile"] = {"mount": profile.mount, "calibration": profile.calibration}
    session["source"] = np.asarray(json.dumps(source))
