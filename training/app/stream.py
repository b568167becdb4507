"""Live output: each frame's avatar state as one JSON line over UDP (`--stream udp://HOST:PORT`).

One datagram per frame, UTF-8 JSON terminated by a newline. The schema (README, "Live stream"):

    {"schema": "llt-jax/avatar/1", "frame": 12, "t": 0.48,
     "trunk": {"position": [x, y, z], "quaternion_wxyz": [w, x, y, z], "yaw": rad},
     "velocity": {"forward": m/s, "left": m/s, "turn": rad/s},
     "feet": {"left": {"position": [...], "quaternion_wxyz": [...], "visible": true, "fit": 2}, "right": {...}},
     "joints": {"left_hip_rotation": rad, ...}}

Positions are metres in the world frame (right-handed, z up, x = the initial heading), quaternions
w-first; `fit` is 2 for a 3D fit, 1 for a planar fit, 0 when the foot is extrapolated.
"""

from __future__ import annotations

import json
import socket
import urllib.parse
from collections.abc import Sequence

import numpy as np

from kinematics.geometry_np import quat_from_matrix
from training.data.session import json_safe

SCHEMA = "llt-jax/avatar/1"
MAX_DATAGRAM = 65000


def parse_stream_url(url: str) -> tuple[str, int]:
    """`udp://HOST:PORT` -> (host, port); a clear ValueError for anything else."""
    expected = (
        f"--stream: expected udp://HOST:PORT with PORT in 1-65535 (e.g. udp://127.0.0.1:9870), got {url!r}"
    )
    parsed = urllib.parse.urlparse(url)
    try:
        port = parsed.port  # urllib raises for a port that is no number or out of range
    except ValueError:
        raise ValueError(expected) from None
    if parsed.scheme != "udp" or not parsed.hostname or port is None or port == 0:
        raise ValueError(expected)
    return parsed.hostname, int(port)


def _quaternion_wxyz(R: np.ndarray) -> list[float]:
    """Unit quaternion (w, x, y, z), w >= 0, of one rotation matrix, as JSON numbers."""
    return [float(v) for v in quat_from_matrix(R)]


def frame_message(frame: int, out, joint_names: Sequence[str]) -> dict:
    """The JSON-ready message of one frame of a `llt_jax.TrackerFrame` (numpy or JAX arrays, no time axis)."""
    T = np.asarray(out.T_world_waist, np.float64)
    feet = np.asarray(out.Ts_world_foot, np.float64)
    fit = np.asarray(out.fit_kind)
    labels = np.asarray(out.labels, np.float64)
    q = np.asarray(out.q, np.float64)
    return {
        "schema": SCHEMA,
        "frame": int(frame),
        "t": float(out.time),
        "trunk": {
            "position": [float(v) for v in T[:3, 3]],
            "quaternion_wxyz": _quaternion_wxyz(T[:3, :3]),
            "yaw": float(np.arctan2(T[1, 0], T[0, 0])),
        },
        "velocity": {"forward": float(labels[0]), "left": float(labels[1]), "turn": float(out.angular_speed)},
        "feet": {
            side: {
                "position": [float(v) for v in feet[f, :3, 3]],
                "quaternion_wxyz": _quaternion_wxyz(feet[f, :3, :3]),
                "visible": bool(fit[f] > 0),
                "fit": int(fit[f]),
            }
            for f, side in enumerate(("left", "right"))
        },
        "joints": {name: float(v) for name, v in zip(joint_names, q, strict=True)},
    }


class UdpStream:
    """Sends one JSON line per frame to `udp://HOST:PORT` (fire and forget: no receiver is needed)."""

    def __init__(self, url: str):
        self.host, self.port = parse_stream_url(url)
        try:
            info = socket.getaddrinfo(self.host, self.port, type=socket.SOCK_DGRAM)[0]
        except socket.gaierror as err:
            raise ValueError(f"--stream: cannot resolve {self.host!r}: {err}") from None
        self.address = info[4]
        self.sock = socket.socket(info[0], socket.SOCK_DGRAM)
        self.sent = 0
        self.failed = 0

    def send(self, message: dict) -> bool:
        """Send one message; False (and `failed` counted) when the network refused it."""
        data = (json.dumps(json_safe(message), separators=(",", ":"), allow_nan=False) + "\n").encode()
        if len(data) > MAX_DATAGRAM:
            raise ValueError(f"stream message of {len(data)} bytes does not fit one UDP datagram")
        try:
            self.sock.sendto(data, self.address)
        except OSError:  # e.g. nobody listening (ICMP port unreachable): must not stop the tracker
            self.failed += 1
            return False
        self.sent += 1
        return True

    def close(self) -> None:
        self.sock.close()

    def __enter__(self) -> UdpStream:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
