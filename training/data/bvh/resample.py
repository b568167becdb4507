"""Resampling a clip's local joint poses from the file's frame rate to the session's.

`resample_times` gives the session times (seconds, every 1 / fps from 0 to the clip's last frame);
`resample_local_poses` slerps the local rotations (F, J, 3, 3) and interpolates the local translations
(F, J, 3) linearly between the two file frames around each time, returning the file's own values
exactly where a time falls on a file frame. Forward kinematics runs afterwards, at the new times.
"""

from __future__ import annotations

import numpy as np

from kinematics.geometry_np import matrix_from_quat, quat_from_matrix, slerp


def resample_times(n_frames: int, file_fps: float, fps: float) -> np.ndarray:
    """Session times (s) from 0 to the clip's last frame time, every 1 / fps."""
    duration = (n_frames - 1) / file_fps
    n = int(np.floor(duration * fps + 1e-6)) + 1
    return np.arange(n) / fps


def resample_local_poses(
    rotations: np.ndarray, translations: np.ndarray, file_fps: float, times: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Local poses (F, J, 3, 3) and (F, J, 3) sampled at the file rate, resampled at `times` (seconds).

    Rotations are slerped (quaternions), translations interpolated linearly, between the two file frames
    around each time. Exactly on a file frame the file's values are returned.
    """
    F = rotations.shape[0]
    u = np.clip(np.asarray(times) * file_fps, 0.0, F - 1)
    i0 = np.minimum(np.floor(u + 1e-9).astype(np.int64), F - 1)
    w = np.clip(u - i0, 0.0, 1.0)
    w = np.where(w < 1e-9, 0.0, w)
    i1 = np.minimum(i0 + 1, F - 1)
    q = quat_from_matrix(rotations)
    qi = slerp(q[i0], q[i1], np.broadcast_to(w[:, None], q[i0].shape[:-1]))
    R = matrix_from_quat(qi)
    exact = w == 0.0
    R[exact] = rotations[i0[exact]]
    t = translations[i0] + w[:, None, None] * (translations[i1] - translations[i0])
    return R, t
