"""What the trunk is told to do: per-frame commands (forward, lateral and turn speeds) and the trunk path.

`sample_commands(rng, n_frames, fps, subject) -> Commands` chains activities (`ACTIVITIES`: walk, slow
and fast walk, curve, sharp turn, turn on the spot, stand, side steps, backward steps) with random dwell
times, then low-passes them so that starts, stops and turns ramp; `scripted_commands(plan, fps)` does
the same from a fixed plan (`DEMO_PLAN`, `QUICK_PLAN`). `integrate_path` turns commands into the smooth
trunk path, `classify_segments` gives each frame its segment class (`STAND`, `STRAIGHT`, `TURN_LEFT`,
`TURN_RIGHT`, `OTHER`), and `smooth` is the Hann low-pass they share with the pelvis.
Batching: numpy over frames; one Python iteration per activity (a few seconds each).
"""

from __future__ import annotations

import math
from typing import Any, NamedTuple

import numpy as np

from llt_jax.metrics import OTHER, STAND, STRAIGHT, TURN_LEFT, TURN_RIGHT


class Commands(NamedTuple):
    """Per-frame commands of the trunk, in its heading frame. Shapes: (T,) each.

    v_fwd, v_lat (m/s), omega (rad/s, + = left), activity (int8 index into `ACTIVITIES`).
    """

    v_fwd: np.ndarray
    v_lat: np.ndarray
    omega: np.ndarray
    activity: np.ndarray


ACTIVITIES = ("walk", "slow", "fast", "curve", "turn", "spot_turn", "stand", "side", "back")
_NEXT = {  # activity -> (successors, weights): turns follow and precede walking, spot turns start at rest
    "walk": (
        ("walk", "slow", "fast", "curve", "turn", "stand", "side", "back"),
        (1, 1, 1, 3, 4, 2.5, 0.6, 0.6),
    ),
    "slow": (("walk", "curve", "turn", "stand", "side", "back"), (3, 1, 1.5, 1.5, 0.7, 0.7)),
    "fast": (("walk", "curve", "turn"), (3, 1, 1.5)),
    "curve": (("walk", "slow", "turn", "curve", "stand"), (4, 1, 1.5, 1, 1)),
    "turn": (("walk", "slow", "curve"), (5, 1, 1)),
    "spot_turn": (("stand", "walk", "slow"), (2, 3, 1)),
    "stand": (("walk", "slow", "spot_turn", "side", "back"), (4, 1.5, 2, 1, 0.8)),
    "side": (("stand", "walk", "side", "back"), (2, 2, 0.7, 0.5)),
    "back": (("stand", "walk", "side"), (2.5, 2, 0.7)),
}


def smooth(x: np.ndarray, width: int) -> np.ndarray:
    """Hann-window low-pass (edges padded with the end values); preserves the integral of plateaus."""
    if width <= 1:
        return x
    kernel = np.hanning(width + 2)[1:-1]
    kernel /= kernel.sum()
    pad = width // 2
    padded = np.concatenate([np.full(pad, x[0]), x, np.full(width - 1 - pad, x[-1])])
    return np.convolve(padded, kernel, mode="valid")


def sample_commands(rng: np.random.Generator, n_frames: int, fps: float, subject: dict[str, Any]) -> Commands:
    """Commands for `n_frames`: a chain of activities with random dwell times, then low-passed.

    One Python iteration per activity (a few seconds each); the smoothing and noise are vectorised.
    """
    v = np.zeros(n_frames)
    vl = np.zeros(n_frames)
    w = np.zeros(n_frames)
    act = np.zeros(n_frames, np.int8)
    walk_gain = np.zeros(n_frames)  # where slow random wandering of speed and heading applies
    pref = subject["preferred_speed"]
    name, speed = "stand", 0.0
    i = int(rng.uniform(1.0, 3.0) * fps)  # every session starts standing
    act[:i] = ACTIVITIES.index("stand")
    while i < n_frames:
        names, weights = _NEXT[name]
        p = np.asarray(weights, float)
        name = names[rng.choice(len(names), p=p / p.sum())]
        vf = vs = om = 0.0
        wander = 0.0
        if name == "walk":
            speed = float(np.clip(rng.normal(pref, 0.15), 0.5, 1.6))
            vf, dur, wander = speed, rng.uniform(4.0, 16.0), 1.0
        elif name == "slow":
            speed = float(rng.uniform(0.3, 0.6))
            vf, dur, wander = speed, rng.uniform(3.0, 9.0), 0.5
        elif name == "fast":
            speed = float(rng.uniform(1.5, 1.8))
            vf, dur, wander = speed, rng.uniform(3.0, 8.0), 0.7
        elif name == "curve":
            speed = float(np.clip(rng.normal(pref * 0.9, 0.2), 0.4, 1.5))
            vf, dur, wander = speed, rng.uniform(2.5, 8.0), 0.5
            om = float(rng.choice([-1.0, 1.0]) * np.deg2rad(rng.uniform(14.0, 45.0)))
        elif name == "turn":  # a sharp turn of 80-200 degrees at about 55-100 degrees/s (GAIT-STATS 4)
            speed = float(max(speed, 0.6) * rng.uniform(0.85, 1.0))
            rate = np.deg2rad(rng.uniform(50.0, 90.0))
            angle = np.deg2rad(rng.uniform(80.0, 110.0) if rng.random() < 0.8 else rng.uniform(110.0, 200.0))
            vf, om, dur = speed, float(rng.choice([-1.0, 1.0]) * rate), angle / rate
        elif name == "spot_turn":
            rate = np.deg2rad(rng.uniform(45.0, 90.0))
            angle = np.deg2rad(rng.uniform(60.0, 190.0))
            om, dur, speed = float(rng.choice([-1.0, 1.0]) * rate), angle / rate, 0.0
        elif name == "stand":
            dur, speed = rng.uniform(1.5, 7.0), 0.0
        elif name == "side":
            vs, vf, dur, speed = (
                float(rng.choice([-1.0, 1.0]) * rng.uniform(0.15, 0.4)),
                0.0,
                rng.uniform(1.5, 4.0),
                0.0,
            )
        elif name == "back":
            vf, dur, speed = -float(rng.uniform(0.2, 0.5)), rng.uniform(1.5, 3.5), 0.0
        j = min(n_frames, i + max(1, int(round(dur * fps))))
        v[i:j], vl[i:j], w[i:j], act[i:j], walk_gain[i:j] = vf, vs, om, ACTIVITIES.index(name), wander
        i = j

    # Slow wandering of speed and heading while walking (low-passed white noise), then the ramps.
    noise_v = smooth(rng.normal(0.0, 1.0, n_frames), int(3.0 * fps)) * math.sqrt(3.0 * fps / 1.5)
    noise_w = smooth(rng.normal(0.0, 1.0, n_frames), int(2.0 * fps)) * math.sqrt(2.0 * fps / 1.5)
    gain = smooth(walk_gain, int(1.0 * fps))
    v = v + gain * 0.05 * noise_v
    w = w + gain * np.deg2rad(3.0) * noise_w
    v_fwd = smooth(v, int(1.4 * fps))
    v_lat = smooth(vl, int(0.7 * fps))
    omega = smooth(w, int(0.8 * fps))
    return Commands(v_fwd, v_lat, omega, act)


# A demo walk: stand, straight, a left turn, straight, a right turn, straight, stand (`llt demo`).
DEMO_PLAN = (
    ("stand", 3.0, 0.0, 0.0),
    ("walk", 5.0, 1.2, 0.0),
    ("turn", 1.5, 1.1, 60.0),
    ("walk", 5.0, 1.2, 0.0),
    ("turn", 1.5, 1.1, -60.0),
    ("walk", 5.0, 1.2, 0.0),
    ("stand", 2.5, 0.0, 0.0),
)


# The same, short: a smoke test of the whole demo (`llt demo --quick`).
QUICK_PLAN = (
    ("stand", 2.2, 0.0, 0.0),
    ("walk", 1.6, 1.2, 0.0),
    ("turn", 0.8, 1.1, 60.0),
)


def scripted_commands(plan, fps: float) -> Commands:
    """Commands from a plan of `(activity, seconds, v_fwd m/s, omega deg/s)` pieces, low-passed as the
    sampled ones are (so ramps and turns look the same). `activity` is one of `ACTIVITIES`."""
    v, w, act = [], [], []
    for k, (name, seconds, v_fwd, omega_deg) in enumerate(plan):
        if name not in ACTIVITIES:
            raise ValueError(f"plan piece {k}: unknown activity {name!r} (one of {', '.join(ACTIVITIES)})")
        if not seconds > 0:
            raise ValueError(f"plan piece {k}: seconds must be positive, got {seconds}")
        n = max(1, int(round(seconds * fps)))
        v.append(np.full(n, float(v_fwd)))
        w.append(np.full(n, np.deg2rad(float(omega_deg))))
        act.append(np.full(n, ACTIVITIES.index(name), np.int8))
    v, w = np.concatenate(v), np.concatenate(w)
    return Commands(
        smooth(v, int(1.4 * fps)), np.zeros_like(v), smooth(w, int(0.8 * fps)), np.concatenate(act)
    )


def integrate_path(cmd: Commands, fps: float) -> tuple[np.ndarray, np.ndarray]:
    """The smooth trunk path: positions (T, 2) and heading (T,), starting at the origin facing +x."""
    dt = 1.0 / fps
    psi = np.concatenate([[0.0], np.cumsum(cmd.omega[:-1] * dt)])
    c, s = np.cos(psi), np.sin(psi)
    step = np.stack([c * cmd.v_fwd - s * cmd.v_lat, s * cmd.v_fwd + c * cmd.v_lat], axis=-1) * dt
    p = np.concatenate([np.zeros((1, 2)), np.cumsum(step[:-1], axis=0)])
    return p, psi


def classify_segments(cmd: Commands) -> np.ndarray:
    """Segment class per frame from the (smooth) commands: 0 stand, 1 straight, 2/3 turn left/right, 4 other.

    Turning means |omega| >= 0.2 rad/s (11.5 deg/s), on the spot included; standing means speed < 0.1 m/s
    and no turn; straight means walking forward (v_fwd >= 0.1 m/s, lateral speed below half of it)
    without turning; side steps and backward steps are "other".
    """
    speed = np.hypot(cmd.v_fwd, cmd.v_lat)
    seg = np.full(cmd.v_fwd.shape, OTHER, np.int8)
    forward = (cmd.v_fwd >= 0.1) & (np.abs(cmd.v_lat) < 0.5 * cmd.v_fwd)
    seg[forward] = STRAIGHT
    seg[(speed < 0.1)] = STAND
    seg[cmd.omega >= 0.2] = TURN_LEFT
    seg[cmd.omega <= -0.2] = TURN_RIGHT
    return seg
