"""How the body moves: a procedural walker with planned footsteps, heel-toe rocking feet and a swaying pelvis.

Nothing here knows about the camera; the walker's output is a `Motion` (poses per frame), which
`training.sim.observe.observe` and `training.data.session.build_session` turn into what the waist camera sees.

Pipeline (docs/simulator.md):
1. `sample_subject(rng)`: body dimensions and gait style (a dict, stored in the session's `subject`).
2. `sample_commands(rng, n_frames, fps, subject)`: forward speed, lateral speed and turn rate as smooth
   random processes built from activities with dwell times (walk, slow/fast walk, curve, sharp turn,
   turn on the spot, stand, side steps, backward steps), low-passed so starts, stops and turns ramp.
3. The commands integrate to a smooth trunk path; `plan_footsteps` walks along it (one Python iteration
   per footstep) placing alternating footholds, with cadence and step length following speed.
4. Everything per frame is vectorised: feet (stance fixed on the floor, heel rocker after heel strike,
   toe rocker before toe off, minimum-jerk swing with lift), pelvis (bob, lateral sway, yaw sway, roll,
   pitch, kept within reach of the legs), knees by two-link IK, and the `segment` class of each frame.

Public API: `Motion`, `sample_subject`, `sample_commands`, `Commands`, `plan_footsteps`, `Footsteps`,
`simulate_motion(rng, minutes, fps=25.0, subject=None) -> Motion`, `measure_gait(motion) -> dict`
(the gait statistics of ../shared/data/bandai-walk/GAIT-STATS.md, measured the same way),
`simulate_session(seed, minutes, fps=25.0, smoothing_window=0) -> dict`,
`simulate_sessions(minutes, seed, fps=25.0, sessions=1, smoothing_window=0) -> list[dict]` and
`iter_sessions(...)` (the same, one session at a time).
Batching: numpy over frames; float64 inside, poses returned as float64 (sessions store float32).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Iterator
from typing import Any, NamedTuple

import numpy as np

SIMULATOR_VERSION = 1
STAND, STRAIGHT, TURN_LEFT, TURN_RIGHT, OTHER = 0, 1, 2, 3, 4
# Sole points of the rigid shoe, as fractions of the shoe length ahead of the ankle joint (on the floor
# when flat): the heel rocker turns about the back of the heel, the toe rocker about the toe tip.
HEEL_X, TOE_X = -0.25, 0.75


class Motion(NamedTuple):
    """Poses of one recording; the only thing the camera model needs (plus the subject for the file).

    T_world_waist (T, 4, 4): the pelvis, x forward, y left, z up when upright, world z up.
    T_world_foot (T, 2, 4, 4): each foot, origin at the ankle joint, x to the toes, z up when flat.
    legs_world (T, 2, 3, 3): hip, knee, ankle positions per leg (for leg occlusion); or None.
    segment (T,) int8: 0 stand, 1 straight, 2 turn left, 3 turn right, 4 other.
    fps: frames per second. subject: dict of body dimensions (JSON-serialisable).
    contact (T, 2) bool or None: ground truth stance (the foot carries weight on the floor).
    """

    T_world_waist: np.ndarray
    T_world_foot: np.ndarray
    legs_world: np.ndarray | None
    segment: np.ndarray
    fps: float
    subject: dict
    contact: np.ndarray | None = None


# ----------------------------------------------------------------------------------------------------
# Subjects


def sample_subject(rng: np.random.Generator) -> dict[str, Any]:
    """Body dimensions and gait style of one person (lengths in m, angles in degrees).

    Ranges follow adult anthropometry and ../shared/data/bandai-walk/GAIT-STATS.md (walk, all styles):
    cadence at 1.2 m/s about 1.65-2.1 steps/s, step width 0.03-0.17 m, toe-out -5..20 degrees with the
    right foot 3-11 degrees more outward, pelvis bob 3-10 cm, lateral sway 4-9 cm and yaw sway 8-27
    degrees peak to peak per stride, foot pitch +18 degrees at heel strike and -40 at toe off.
    """
    height = float(rng.uniform(1.55, 1.92))
    leg = 0.475 * height * float(rng.uniform(0.97, 1.03))  # hip joint to ankle joint
    thigh_fraction = float(rng.uniform(0.51, 0.55))
    foot_length = 0.152 * height * float(rng.uniform(0.96, 1.04)) + 0.015  # shoe length
    toe_out_left = float(np.clip(rng.normal(6.0, 6.0), -14.0, 16.0))
    leg_scale = math.sqrt(0.80 / leg)
    return {
        "body_height": round(height, 4),
        "leg_length": round(leg, 4),
        "thigh_length": round(leg * thigh_fraction, 4),
        "shank_length": round(leg * (1.0 - thigh_fraction), 4),
        "hip_width": round(float(rng.uniform(0.16, 0.22)) * height / 1.72, 4),  # between hip joints
        "hip_drop": round(float(rng.uniform(0.05, 0.07)), 4),  # pelvis origin above the hip joints
        "foot_length": round(foot_length, 4),
        "ankle_height": round(float(rng.uniform(0.085, 0.11)), 4),  # shod ankle joint above the floor
        "shoe_size_eu": round(1.5 * ((foot_length - 0.015) * 100.0 + 1.5) * 2.0) / 2.0,
        "preferred_speed": round(float(np.clip(rng.normal(1.25, 0.12), 0.95, 1.55)), 3),
        "cadence_ref": round(float(np.clip(rng.normal(1.83, 0.11), 1.6, 2.15)) * leg_scale, 4),
        "step_width": round(float(np.clip(0.09 * math.exp(rng.normal(0.0, 0.3)), 0.03, 0.17)), 4),
        "toe_out_left_deg": round(toe_out_left, 2),
        "toe_out_right_deg": round(toe_out_left + float(rng.uniform(3.0, 11.0)), 2),
        "bob": round(float(np.clip(rng.lognormal(math.log(0.07), 0.3), 0.035, 0.13)), 4),
        "sway": round(float(np.clip(rng.lognormal(math.log(0.062), 0.25), 0.035, 0.1)), 4),
        "yaw_sway_deg": round(float(np.clip(rng.normal(16.5, 5.0), 6.0, 30.0)), 2),
        "pelvis_roll_deg": round(float(rng.uniform(6.0, 12.0)), 2),
        "pelvis_pitch_deg": round(float(rng.uniform(4.0, 9.0)), 2),
        "pitch_heel_strike_deg": round(float(np.clip(rng.normal(21.0, 7.0), 4.0, 32.0)), 2),
        "pitch_toe_off_deg": round(float(np.clip(rng.normal(-45.0, 5.0), -56.0, -34.0)), 2),
        "stance_fraction": round(float(rng.uniform(0.54, 0.60)), 4),
        "ankle_behind_pelvis": round(float(rng.uniform(0.07, 0.12)), 4),
    }


def cadence(speed: np.ndarray | float, subject: dict[str, Any]) -> np.ndarray:
    """Steps per second for a walking speed (m/s): cadence_ref * (v / 1.2)**0.3, clipped to 1.4-2.4."""
    v = np.maximum(np.abs(np.asarray(speed, float)), 1e-3)
    return np.clip(subject["cadence_ref"] * (v / 1.2) ** 0.3, 1.4, 2.4)


# ----------------------------------------------------------------------------------------------------
# Commands: smooth random processes with dwell times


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


def _smooth(x: np.ndarray, width: int) -> np.ndarray:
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
    noise_v = _smooth(rng.normal(0.0, 1.0, n_frames), int(3.0 * fps)) * math.sqrt(3.0 * fps / 1.5)
    noise_w = _smooth(rng.normal(0.0, 1.0, n_frames), int(2.0 * fps)) * math.sqrt(2.0 * fps / 1.5)
    gain = _smooth(walk_gain, int(1.0 * fps))
    v = v + gain * 0.05 * noise_v
    w = w + gain * np.deg2rad(3.0) * noise_w
    v_fwd = _smooth(v, int(1.4 * fps))
    v_lat = _smooth(vl, int(0.7 * fps))
    omega = _smooth(w, int(0.8 * fps))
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
        _smooth(v, int(1.4 * fps)), np.zeros_like(v), _smooth(w, int(0.8 * fps)), np.concatenate(act)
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


# ----------------------------------------------------------------------------------------------------
# Footsteps (one loop iteration per step)


class Footsteps(NamedTuple):
    """Planned steps, in time order. Shapes (K,), K steps; the first two rows are the initial stance.

    foot (0 left, 1 right); t_off (toe off, s; -inf for the initial stance); t_on (heel strike, s);
    x, y, yaw (ankle position on the floor and foot heading of the foothold, toe-out included);
    intensity (0..1, scales heel-strike and toe-off pitch: 0 for backward, sideways and tiny steps).
    """

    foot: np.ndarray
    t_off: np.ndarray
    t_on: np.ndarray
    x: np.ndarray
    y: np.ndarray
    yaw: np.ndarray
    intensity: np.ndarray


def plan_footsteps(path_xy: np.ndarray, psi: np.ndarray, cmd: Commands, fps: float, subject: dict[str, Any]):
    """Alternating footholds along the path; cadence and step length follow the commanded speed.

    A foot lands where the trunk will be at its mid-stance, half a step width to its side, with its
    toe-out. Steps stop when no motion is commanded and both feet stand in their neutral place, and
    start again (the foot on the side of the coming motion first) when motion is commanded.
    Returns (Footsteps, step_period (K,) seconds).
    """
    n = path_xy.shape[0]
    half_width = 0.5 * subject["step_width"]
    back = subject["ankle_behind_pelvis"]
    toe_out = np.deg2rad([subject["toe_out_left_deg"], -subject["toe_out_right_deg"]])
    side = np.array([1.0, -1.0])
    swing_fraction = 1.0 - subject["stance_fraction"]  # of a stride
    speed_eff = np.maximum.reduce([np.abs(cmd.v_fwd), 1.6 * np.abs(cmd.v_lat), 0.45 * np.abs(cmd.omega)])
    need = (np.abs(cmd.v_fwd) > 0.05) | (np.abs(cmd.v_lat) > 0.04) | (np.abs(cmd.omega) > 0.12)
    idx = np.where(need, np.arange(n), n)
    next_need = np.minimum.accumulate(idx[::-1])[::-1]

    def at(t: float) -> tuple[float, float, float]:
        k = min(max(t * fps, 0.0), n - 1.0)
        i0 = int(k)
        i1 = min(i0 + 1, n - 1)
        a = k - i0
        xy = path_xy[i0] * (1 - a) + path_xy[i1] * a
        return float(xy[0]), float(xy[1]), float(psi[i0] * (1 - a) + psi[i1] * a)  # psi is continuous

    def foothold(t: float, f: int) -> tuple[float, float, float]:
        x, y, h = at(t)
        c, s = math.cos(h), math.sin(h)
        lx, ly = -back, side[f] * half_width
        return x + c * lx - s * ly, y + s * lx + c * ly, h + toe_out[f]

    steps: list[tuple[int, float, float, float, float, float, float]] = []
    periods: list[float] = []
    current = []
    for f in (0, 1):
        fx, fy, fyaw = foothold(0.0, f)
        steps.append((f, -math.inf, -math.inf, fx, fy, fyaw, 0.0))
        periods.append(1.0 / subject["cadence_ref"])
        current.append((fx, fy, fyaw))
    t = 0.0
    stepping = False
    foot = 0
    max_step = 1.1 * subject["leg_length"]
    while True:
        i = int(t * fps)
        if i >= n:
            break
        if not stepping:
            j = int(next_need[i])
            if j >= n:
                break
            t = j / fps
            stepping = True
            # The foot on the side of the coming lateral motion or turn steps first.
            lookahead = min(j + int(0.5 * fps), n - 1)
            cue = cmd.v_lat[lookahead] + 0.3 * cmd.omega[lookahead]
            foot = 0 if cue > 0.02 else 1 if cue < -0.02 else _default_first_foot(j)
            t_off = t
        i = min(int(t * fps), n - 1)
        v_now = speed_eff[min(i + int(0.3 * fps), n - 1)]
        # Cadence follows speed; a step never exceeds 1.1 leg lengths (short legs step faster).
        period = min(1.0 / float(cadence(v_now, subject)), max_step / max(v_now, 1e-3))
        swing = 2.0 * swing_fraction * period
        t_on = t_off + swing
        t_mid = t_on + (1.0 - swing_fraction) * period  # about mid-stance of this foot
        fx, fy, fyaw = foothold(t_mid, foot)
        ox, oy, oyaw = current[1 - foot]
        # Keep the feet from crossing: the landing foot stays >= 6 cm to its side of the other foot.
        c, s = math.cos(fyaw - toe_out[foot]), math.sin(fyaw - toe_out[foot])
        lateral = -s * (fx - ox) + c * (fy - oy)
        min_lat = 0.06
        if side[foot] * lateral < min_lat:
            shift = side[foot] * min_lat - lateral
            fx, fy = fx - s * shift, fy + c * shift
        px, py, _ = current[foot]
        heading = fyaw - toe_out[foot]
        forward = math.cos(heading) * (fx - px) + math.sin(heading) * (fy - py)
        intensity = float(np.clip((forward - 0.15) / 0.9, 0.0, 1.0))
        steps.append((foot, t_off, t_on, fx, fy, fyaw, intensity))
        periods.append(period)
        current[foot] = (fx, fy, fyaw)
        # Continue while motion is commanded or either foot is away from its neutral place.
        t_next = t_on + period - swing
        k = min(int(t_next * fps), n - 1)
        still = not bool(need[k : min(k + int(0.4 * fps), n)].any())
        if still:
            settled = True
            for f in (0, 1):
                nx, ny, nyaw = foothold(t_next, f)
                cx_, cy_, cyaw = current[f]
                if math.hypot(nx - cx_, ny - cy_) > 0.04 or abs(_wrap(nyaw - cyaw)) > np.deg2rad(8.0):
                    settled = False
            if settled:
                stepping = False
                t = t_on + 0.2
                continue
        foot = 1 - foot
        t_off = t_next
        t = t_next
    arr = np.array(steps, dtype=float)
    return (
        Footsteps(
            foot=arr[:, 0].astype(np.int64),
            t_off=arr[:, 1],
            t_on=arr[:, 2],
            x=arr[:, 3],
            y=arr[:, 4],
            yaw=arr[:, 5],
            intensity=arr[:, 6],
        ),
        np.array(periods),
    )


def _default_first_foot(j: int) -> int:
    """Left or right for a start with no lateral cue: a fixed function of the start frame."""
    return (j // 7) % 2


def _wrap(a: float) -> float:
    return (a + math.pi) % (2.0 * math.pi) - math.pi


# ----------------------------------------------------------------------------------------------------
# Per-frame feet


def _minjerk(s: np.ndarray) -> np.ndarray:
    s = np.clip(s, 0.0, 1.0)
    return s**3 * (10.0 - 15.0 * s + 6.0 * s * s)


def _smoothstep(s: np.ndarray) -> np.ndarray:
    s = np.clip(s, 0.0, 1.0)
    return s * s * (3.0 - 2.0 * s)


def _foot_pose(x, y, z, yaw, pitch) -> np.ndarray:
    """(..., 4, 4) foot poses: yaw about z, then pitch (+ = toes up) about the foot's y axis."""
    cy, sy = np.cos(yaw), np.sin(yaw)
    cp, sp = np.cos(pitch), np.sin(pitch)
    T = np.zeros(np.shape(x) + (4, 4))
    # R = Rz(yaw) @ Ry(-pitch): x axis (cp*cy, cp*sy, sp), y axis (-sy, cy, 0), z axis (-sp*cy, -sp*sy, cp)
    T[..., 0, 0], T[..., 1, 0], T[..., 2, 0] = cp * cy, cp * sy, sp
    T[..., 0, 1], T[..., 1, 1], T[..., 2, 1] = -sy, cy, 0.0
    T[..., 0, 2], T[..., 1, 2], T[..., 2, 2] = -sp * cy, -sp * sy, cp
    T[..., 0, 3], T[..., 1, 3], T[..., 2, 3] = x, y, z
    T[..., 3, 3] = 1.0
    return T


def _rocked_ankle(x, y, yaw, pitch, pivot_x, ankle_height):
    """Ankle position of a foot flat at (x, y, yaw) rotated by `pitch` about a floor point `pivot_x` ahead."""
    # In the foot's vertical plane: ankle relative to pivot is (-pivot_x, ankle_height) when flat.
    cp, sp = np.cos(pitch), np.sin(pitch)
    rel_x = -pivot_x * cp - ankle_height * sp
    rel_z = -pivot_x * sp + ankle_height * cp
    fwd = pivot_x + rel_x
    return x + np.cos(yaw) * fwd, y + np.sin(yaw) * fwd, rel_z


def feet_trajectories(steps: Footsteps, periods: np.ndarray, n: int, fps: float, subject: dict[str, Any]):
    """Foot poses (T, 2, 4, 4) and contact (T, 2) from the planned steps, vectorised over frames."""
    t = np.arange(n) / fps
    h = subject["ankle_height"]
    L = subject["foot_length"]
    heel_x, toe_x = HEEL_X * L, TOE_X * L  # rocker pivots on the floor, relative to the ankle
    pitch_hs = np.deg2rad(subject["pitch_heel_strike_deg"])
    pitch_to = np.deg2rad(subject["pitch_toe_off_deg"])
    poses = np.zeros((n, 2, 4, 4))
    contact = np.zeros((n, 2), bool)
    for f in (0, 1):
        rows = np.flatnonzero(steps.foot == f)
        on = steps.t_on[rows]
        off_next = np.append(steps.t_off[rows[1:]], np.inf)  # this foothold's stance ends at the next toe off
        x, y, yaw, k = steps.x[rows], steps.y[rows], np.unwrap(steps.yaw[rows]), steps.intensity[rows]
        per = periods[rows]
        per_next = np.append(per[1:], per[-1])
        k_next = np.append(k[1:], 0.0)
        # Frame -> foothold index j (the last heel strike at or before t); before the first is index 0.
        j = np.clip(np.searchsorted(on, t, side="right") - 1, 0, len(rows) - 1)
        in_stance = t < off_next[j]
        # Stance on foothold j: heel rocker after heel strike, flat, toe rocker before the next toe off.
        u_heel = (t - on[j]) / (0.22 * per[j])
        p_heel = k[j] * pitch_hs * (1.0 - _smoothstep(u_heel))
        toe_dur = 0.45 * per_next[j]
        u_toe = 1.0 - (off_next[j] - t) / toe_dur
        p_toe = k_next[j] * pitch_to * np.clip(u_toe, 0.0, 1.0) ** 2.0
        heel_phase = p_heel > np.abs(p_toe)
        pitch_st = np.where(heel_phase, p_heel, p_toe)
        pivot = np.where(heel_phase, heel_x, toe_x)
        ax, ay, az = _rocked_ankle(x[j], y[j], yaw[j], pitch_st, pivot, h)
        # Swing from foothold j to j + 1 (t between the next toe off and the next heel strike).
        jn = np.minimum(j + 1, len(rows) - 1)
        s = (t - off_next[j]) / np.maximum(on[jn] - off_next[j], 1e-6)
        s = np.clip(s, 0.0, 1.0)
        p0, p1 = k_next[j] * pitch_to, k[jn] * pitch_hs
        x0, y0, z0 = _rocked_ankle(x[j], y[j], yaw[j], p0, toe_x, h)
        x1, y1, z1 = _rocked_ankle(x[jn], y[jn], yaw[jn], p1, heel_x, h)
        m = _minjerk(s)
        # The foot leaves with some forward speed (it was rolling over the toe) and lands softly.
        m_h = 0.75 * m + 0.25 * (1.0 - (1.0 - s) ** 2)
        sx = x0 + (x1 - x0) * m_h
        sy = y0 + (y1 - y0) * m_h
        syaw = yaw[j] + (yaw[jn] - yaw[j]) * _minjerk(1.2 * s)
        # The swing foot passes the stance foot slightly outward (2 cm at mid-swing).
        bulge = (1.0 if f == 0 else -1.0) * 0.02 * np.sin(np.pi * s)
        sx, sy = sx - np.sin(syaw) * bulge, sy + np.cos(syaw) * bulge
        # Pitch: toes keep dropping just after toe off, then lift to the heel-strike angle.
        spitch = (
            p0
            + (p1 - p0) * _smoothstep((s - 0.08) / 0.8)
            - 0.3 * (p1 - p0) * np.sin(np.pi * s) * (1 - s) ** 2
        )
        lift = 0.045 + 0.035 * np.maximum(k_next[j], k[jn])
        sz = z0 + (z1 - z0) * m + lift * np.sin(np.pi * s) * (1.0 - 0.5 * s)
        # Keep the sole above the floor (heel and toe tip at least 1 cm up mid-swing).
        cp, sp = np.cos(spitch), np.sin(spitch)
        toe_tip = sz + toe_x * sp - h * cp
        heel_pt = sz + heel_x * sp - h * cp
        clearance = 0.01 * np.sin(np.pi * s)
        sz = sz + np.maximum(0.0, clearance - np.minimum(toe_tip, heel_pt))
        pose = _foot_pose(
            np.where(in_stance, ax, sx),
            np.where(in_stance, ay, sy),
            np.where(in_stance, az, sz),
            np.where(in_stance, yaw[j], syaw),
            np.where(in_stance, pitch_st, spitch),
        )
        poses[:, f] = pose
        contact[:, f] = in_stance
    return poses, contact


# ----------------------------------------------------------------------------------------------------
# Pelvis and legs


def _rpy_matrix(yaw, pitch, roll) -> np.ndarray:
    """Rz(yaw) @ Ry(pitch) @ Rx(roll), (T, 3, 3)."""
    cy, sy = np.cos(yaw), np.sin(yaw)
    cp, sp = np.cos(pitch), np.sin(pitch)
    cr, sr = np.cos(roll), np.sin(roll)
    R = np.empty(np.shape(yaw) + (3, 3))
    R[..., 0, 0] = cy * cp
    R[..., 0, 1] = cy * sp * sr - sy * cr
    R[..., 0, 2] = cy * sp * cr + sy * sr
    R[..., 1, 0] = sy * cp
    R[..., 1, 1] = sy * sp * sr + cy * cr
    R[..., 1, 2] = sy * sp * cr - cy * sr
    R[..., 2, 0] = -sp
    R[..., 2, 1] = cp * sr
    R[..., 2, 2] = cp * cr
    return R


def pelvis_trajectory(
    path_xy: np.ndarray,
    psi: np.ndarray,
    steps: Footsteps,
    feet: np.ndarray,
    fps: float,
    subject: dict[str, Any],
    rng: np.random.Generator,
) -> np.ndarray:
    """T_world_waist (T, 4, 4): the path plus the stride's bob, lateral sway, yaw sway, roll and pitch.

    The oscillations are locked to the heel strikes (one bob and one pitch cycle per step, one sway, yaw
    and roll cycle per stride) and scale with step length; the pelvis is kept low enough for both legs
    to reach their ankles.
    """
    n = path_xy.shape[0]
    t = np.arange(n) / fps
    real = np.isfinite(steps.t_on)
    on = steps.t_on[real]
    foot = steps.foot[real]
    # Step length of each step (distance between consecutive opposite footholds), for the amplitudes.
    xs, ys = steps.x[real], steps.y[real]
    if len(on) >= 2:
        dist = np.hypot(np.diff(xs), np.diff(ys))
        amp = np.clip(np.append(dist[:1], dist) / 0.65, 0.0, 1.3) ** 1.0
    else:
        amp = np.zeros(len(on))
    # Frame -> step interval k (from heel strike k to k + 1); outside walking the amplitude is zero.
    k = np.searchsorted(on, t, side="right") - 1
    valid = (k >= 0) & (k < len(on) - 1)
    kc = np.clip(k, 0, max(len(on) - 2, 0))
    if len(on) >= 2:
        t0, t1 = on[kc], on[kc + 1]
        gap = t1 - t0
        frac = np.clip((t - t0) / np.maximum(gap, 1e-6), 0.0, 1.0)
        valid &= gap < 1.2  # a pause: no stride oscillation
        a = np.where(valid, amp[kc] + (amp[kc + 1] - amp[kc]) * frac, 0.0)
        sgn = np.where(foot[kc] == 0, 1.0, -1.0)
    else:
        frac = np.zeros(n)
        a = np.zeros(n)
        sgn = np.ones(n)
    a = _smooth(a, 5)
    bob = subject["bob"] * a * 0.5 * (1.0 + np.cos(2.0 * np.pi * frac))  # 1 at heel strike, 0 at mid-stance
    sway = 0.5 * subject["sway"] * a * sgn * np.sin(np.pi * frac)
    yaw_sway = -0.5 * np.deg2rad(subject["yaw_sway_deg"]) * a * sgn * np.cos(np.pi * frac)
    roll = 0.5 * np.deg2rad(subject["pelvis_roll_deg"]) * a * sgn * np.sin(np.pi * frac)
    pitch = 0.5 * np.deg2rad(subject["pelvis_pitch_deg"]) * a * np.cos(2.0 * np.pi * frac)
    # Postural sway while standing and walking: a few millimetres and a degree, slowly.
    wobble = np.stack([_smooth(rng.normal(0.0, 1.0, n), int(2.0 * fps)) for _ in range(3)]) * math.sqrt(
        2.0 * fps
    )
    yaw = psi + yaw_sway + np.deg2rad(0.6) * wobble[2]
    c, s = np.cos(psi), np.sin(psi)
    x = path_xy[:, 0] - s * sway + 0.003 * wobble[0]
    y = path_xy[:, 1] + c * sway + 0.003 * wobble[1]

    leg = subject["leg_length"]
    z_nominal = subject["ankle_height"] + subject["hip_drop"] + 0.985 * leg - bob
    # Reach: both hips must stay within 0.995 leg lengths of their ankles (the pelvis drops instead).
    R = _rpy_matrix(yaw, pitch, roll)
    z = z_nominal.copy()
    for side in (1.0, -1.0):
        hip_off = R @ np.array([0.0, side * 0.5 * subject["hip_width"], -subject["hip_drop"]])
        ankle = feet[:, 0 if side > 0 else 1, :3, 3]
        dxy2 = (x + hip_off[:, 0] - ankle[:, 0]) ** 2 + (y + hip_off[:, 1] - ankle[:, 1]) ** 2
        reach = np.sqrt(np.maximum((0.995 * leg) ** 2 - dxy2, 0.0))
        z = np.minimum(z, ankle[:, 2] + reach - hip_off[:, 2])
    z = np.minimum(_smooth(z, 3), z_nominal)
    T = np.zeros((n, 4, 4))
    T[:, :3, :3] = R
    T[:, 0, 3], T[:, 1, 3], T[:, 2, 3] = x, y, z
    T[:, 3, 3] = 1.0
    return T


def leg_joints(T_world_waist: np.ndarray, T_world_foot: np.ndarray, subject: dict[str, Any]) -> np.ndarray:
    """legs_world (T, 2, 3, 3): hip, knee, ankle per leg; knees by two-link IK, bending toward the toes."""
    a, b = subject["thigh_length"], subject["shank_length"]
    out = np.zeros(T_world_foot.shape[:2] + (3, 3))
    for f, side in ((0, 1.0), (1, -1.0)):
        hip = T_world_waist[:, :3, 3] + T_world_waist[:, :3, :3] @ np.array(
            [0.0, side * 0.5 * subject["hip_width"], -subject["hip_drop"]]
        )
        ankle = T_world_foot[:, f, :3, 3]
        d_vec = ankle - hip
        d = np.linalg.norm(d_vec, axis=-1)
        u = d_vec / np.maximum(d, 1e-9)[:, None]
        hint = T_world_foot[:, f, :3, 0] * np.array([1.0, 1.0, 0.0]) + 0.3 * T_world_waist[:, :3, 0]
        w = hint - np.sum(hint * u, -1, keepdims=True) * u
        w /= np.maximum(np.linalg.norm(w, axis=-1, keepdims=True), 1e-9)
        dc = np.clip(d, abs(a - b) + 1e-4, a + b - 1e-6)
        cos_hip = np.clip((a * a + dc * dc - b * b) / (2.0 * a * dc), -1.0, 1.0)
        knee = hip + a * (cos_hip[:, None] * u + np.sqrt(1.0 - cos_hip**2)[:, None] * w)
        out[:, f, 0], out[:, f, 1], out[:, f, 2] = hip, knee, ankle
    return out


# ----------------------------------------------------------------------------------------------------
# The whole walker


def simulate_motion(
    rng: np.random.Generator,
    minutes: float,
    fps: float = 25.0,
    subject: dict[str, Any] | None = None,
    plan=None,
) -> Motion:
    """A walk of `minutes` at `fps`: commands -> path -> footsteps -> feet, pelvis, legs, segments.

    With `plan` (see `scripted_commands`) the commands follow it and `minutes` is ignored."""
    if minutes <= 0 or fps <= 0:
        raise ValueError(f"simulate_motion: minutes and fps must be positive, got {minutes}, {fps}")
    subject = sample_subject(rng) if subject is None else dict(subject)
    if plan is None:
        n = max(2, int(round(minutes * 60.0 * fps)))
        cmd = sample_commands(rng, n, fps, subject)
    else:
        cmd = scripted_commands(plan, fps)
        n = len(cmd.v_fwd)
    path_xy, psi = integrate_path(cmd, fps)
    steps, periods = plan_footsteps(path_xy, psi, cmd, fps, subject)
    feet, contact = feet_trajectories(steps, periods, n, fps, subject)
    T_world_waist = pelvis_trajectory(path_xy, psi, steps, feet, fps, subject, rng)
    legs = leg_joints(T_world_waist, feet, subject)
    return Motion(
        T_world_waist=T_world_waist,
        T_world_foot=feet,
        legs_world=legs,
        segment=classify_segments(cmd),
        fps=float(fps),
        subject=subject,
        contact=contact,
    )


# ----------------------------------------------------------------------------------------------------
# Gait statistics, measured as ../shared/data/bandai-walk/GAIT-STATS.md measures the real clips


def _box(x: np.ndarray, width: int) -> np.ndarray:
    if width <= 1:
        return x
    pad = width // 2
    padded = np.concatenate([np.full(pad, x[0]), x, np.full(width - 1 - pad, x[-1])])
    c = np.concatenate([[0.0], np.cumsum(padded)])
    return (c[width:] - c[:-width]) / width


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """(start, stop) index pairs of the True runs of a 1-d bool array."""
    d = np.diff(np.concatenate([[0], mask.astype(np.int8), [0]]))
    return list(zip(np.flatnonzero(d == 1), np.flatnonzero(d == -1), strict=True))


def _summary(values: list[float] | np.ndarray) -> list[float] | None:
    v = np.asarray(values, float)
    v = v[np.isfinite(v)]
    if v.size == 0:
        return None
    return [float(np.median(v)), float(np.percentile(v, 5)), float(np.percentile(v, 95))]


def measure_gait(motion: Motion, stride_segments: tuple[int, ...] = (STRAIGHT,)) -> dict[str, Any]:
    """Gait statistics of a motion with the definitions of GAIT-STATS.md; each value is [median, p5, p95].

    Stance: a virtual heel point (4 cm behind the ankle) or toe point (the toe tip) on the floor
    (< 3 cm) and slower than 0.5 m/s; steady strides last 0.6-2.0 s with the pelvis at >= 0.5 m/s.
    Strides (and steps) count only where every frame's segment is in `stride_segments` (straight walking,
    like the real `walk` clips). Heading psi is the pelvis yaw; psi_bar its 1 s box average. Returns `speed`, `cadence`,
    `step_length`, `step_width`, `stance_fraction`, `double_support`, `toe_peak` and `ankle_peak`
    (swing heights above the flat-foot height), `pitch_hs`, `pitch_to`, `pitch_range` (degrees),
    `toe_out_left`, `toe_out_right`, `bob`, `sway`, `yaw_sway` (degrees), `ankle_from_pelvis`
    (per foot x, y, z in the heading frame), `raw_turn_rate`, `yaw_rate` (deg/s, moving frames),
    `sharp_turns` (angle, peak rate, time above 15 deg/s, per sharp-turn segment) and counts.
    """
    fps = motion.fps
    n = motion.T_world_waist.shape[0]
    sub = motion.subject
    h, L = sub["ankle_height"], sub["foot_length"]
    Tw, Tf = motion.T_world_waist, motion.T_world_foot
    pel = Tw[:, :3, 3]
    psi = np.unwrap(np.arctan2(Tw[:, 1, 0], Tw[:, 0, 0]))
    psi_bar = _box(psi, int(round(fps)))
    vel = np.gradient(pel[:, :2], axis=0) * fps
    pel_speed = np.linalg.norm(vel, axis=-1)
    pitch = np.arcsin(np.clip(Tf[..., 2, 0], -1.0, 1.0))  # (T, 2), + = toes up
    heel_local = np.array([-0.04, 0.0, -h, 1.0])
    toe_local = np.array([TOE_X * L, 0.0, -h, 1.0])
    toe_joint_local = np.array([0.5 * L, 0.0, -h + 0.04, 1.0])
    heel = (Tf @ heel_local)[..., :3]
    toe = (Tf @ toe_local)[..., :3]
    toe_joint = (Tf @ toe_joint_local)[..., :3]
    ankle = Tf[..., :3, 3]

    def speed_of(p: np.ndarray) -> np.ndarray:
        return np.linalg.norm(np.gradient(p, axis=0), axis=-1) * fps

    in_class = np.isin(motion.segment, stride_segments)
    stance = ((heel[..., 2] < 0.03) & (speed_of(heel) < 0.5)) | ((toe[..., 2] < 0.03) & (speed_of(toe) < 0.5))
    out: dict[str, Any] = {}
    lists: dict[str, list[float]] = {
        k: []
        for k in (
            "speed",
            "cadence",
            "stance_fraction",
            "double_support",
            "toe_peak",
            "ankle_peak",
            "pitch_hs",
            "pitch_to",
            "pitch_range",
            "bob",
            "sway",
            "yaw_sway",
        )
    }
    footholds: list[tuple[float, int, np.ndarray]] = []
    toe_out: dict[int, list[float]] = {0: [], 1: []}
    for f in (0, 1):
        runs = _runs(stance[:, f])
        for a, b in runs:
            flat = np.abs(pitch[a:b, f]) < np.deg2rad(2.0)
            if flat.any():
                footholds.append((a / fps, f, ankle[a:b][flat, f].mean(axis=0)))
                fwd = np.arctan2(Tf[a:b, f, 1, 0], Tf[a:b, f, 0, 0])[flat]
                rel = np.rad2deg(np.angle(np.exp(1j * (fwd - psi_bar[a:b][flat]))))
                toe_out[f].extend((rel if f == 0 else -rel).tolist())
        hs = [a for a, _ in runs]
        to = {a: b for a, b in runs}
        for a, c in zip(hs[:-1], hs[1:], strict=True):
            dur = (c - a) / fps
            if not (0.6 <= dur <= 2.0) or pel_speed[a:c].min() < 0.5 or not in_class[a:c].all():
                continue
            lists["speed"].append(np.sum(np.linalg.norm(np.diff(pel[a : c + 1, :2], axis=0), axis=-1)) / dur)
            lists["cadence"].append(2.0 / dur)
            lists["stance_fraction"].append((to[a] - a) / (c - a))
            lists["double_support"].append(np.mean(stance[a:c, 0] & stance[a:c, 1]))
            b = to[a]
            swing = slice(b, c)
            lists["toe_peak"].append(toe_joint[swing, f, 2].max() - 0.04)
            lists["ankle_peak"].append(ankle[swing, f, 2].max() - h)
            # At the events, between the last frame before and the first frame after (sub-frame).
            lists["pitch_hs"].append(np.rad2deg(0.5 * (pitch[max(a - 1, 0), f] + pitch[a, f])))
            lists["pitch_to"].append(np.rad2deg(0.5 * (pitch[b - 1, f] + pitch[min(b, n - 1), f])))
            lists["pitch_range"].append(np.rad2deg(np.ptp(pitch[a:c, f])))
            if f == 0:  # pelvis per stride, counted once per stride (left strides)
                lists["bob"].append(np.ptp(pel[a:c, 2]))
                chord = pel[c, :2] - pel[a, :2]
                chord /= max(np.linalg.norm(chord), 1e-9)
                lateral = (pel[a:c, 0] - pel[a, 0]) * -chord[1] + (pel[a:c, 1] - pel[a, 1]) * chord[0]
                lists["sway"].append(np.ptp(lateral))
                lists["yaw_sway"].append(np.rad2deg(np.ptp(psi[a:c] - psi_bar[a:c])))
    for key, values in lists.items():
        out[key] = _summary(values)
    out["strides"] = len(lists["cadence"])
    # Step length and width: consecutive opposite footholds against the same-foot line k-1 -> k+1.
    footholds.sort(key=lambda r: r[0])
    lengths, widths = [], []
    for k in range(1, len(footholds) - 1):
        (ta, fa, pa), (_, fb, pb), (tc, fc, pc) = footholds[k - 1], footholds[k], footholds[k + 1]
        if fa != fc or fa == fb or tc - ta > 2.0:
            continue
        i0, i1 = int(ta * fps), int(tc * fps)
        if pel_speed[i0:i1].min() < 0.5 or not in_class[i0:i1].all():
            continue
        line = pc[:2] - pa[:2]
        norm = np.linalg.norm(line)
        if norm < 0.2:
            continue
        u = line / norm
        rel = pb[:2] - pa[:2]
        lengths.append(float(np.dot(rel, u)))
        widths.append(float(abs(rel[0] * u[1] - rel[1] * u[0])))
    out["step_length"] = _summary(lengths)
    out["step_width"] = _summary(widths)
    out["toe_out_left"] = _summary(toe_out[0])
    out["toe_out_right"] = _summary(toe_out[1])
    # Feet from the pelvis in the heading frame, moving frames.
    moving = pel_speed >= 0.1
    c, s = np.cos(psi), np.sin(psi)
    rel = ankle - pel[:, None, :]
    x = c[:, None] * rel[..., 0] + s[:, None] * rel[..., 1]
    y = -s[:, None] * rel[..., 0] + c[:, None] * rel[..., 1]
    out["ankle_from_pelvis"] = {
        foot: {"x": _summary(x[moving, f]), "y": _summary(y[moving, f]), "z": _summary(rel[moving, f, 2])}
        for f, foot in enumerate(("left", "right"))
    }
    raw = np.rad2deg(np.angle(np.exp(1j * np.diff(psi)))) * fps
    yaw_rate = np.rad2deg(np.gradient(psi_bar)) * fps
    straight = (motion.segment == STRAIGHT) & moving
    out["raw_turn_rate_straight"] = _summary(raw[straight[:-1]])
    out["yaw_rate_straight"] = _summary(yaw_rate[straight])
    turns = []
    for seg_class in (TURN_LEFT, TURN_RIGHT):
        for a, b in _runs(motion.segment == seg_class):
            rate = yaw_rate[a:b] * (1.0 if seg_class == TURN_LEFT else -1.0)
            if rate.max() < 45.0 or pel_speed[a:b].mean() < 0.3:
                continue  # curves and turns on the spot are not GAIT-STATS' walking turns
            turns.append(
                (
                    float(np.rad2deg(psi_bar[b - 1] - psi_bar[a])),
                    float(rate.max()),
                    float(np.sum(rate > 15.0) / fps),
                )
            )
    out["sharp_turns"] = {
        "count": len(turns),
        "angle_abs": _summary([abs(t[0]) for t in turns]),
        "peak_rate": _summary([t[1] for t in turns]),
        "time_above_15": _summary([t[2] for t in turns]),
    }
    return out


# ----------------------------------------------------------------------------------------------------
# Sessions: walker + camera + labels


def simulate_session(
    seed: int | np.random.SeedSequence,
    minutes: float,
    fps: float = 25.0,
    smoothing_window: int = 0,
    noise: Any = None,
    source_extra: dict[str, Any] | None = None,
    plan=None,
) -> dict[str, np.ndarray]:
    """One validated session dict (format 1): a sampled subject, shoe template and camera rig.

    The motion and the camera draw from separate child streams of `seed`, so changing the camera's
    noise model leaves the walk unchanged. `noise` is a `training.sim.observe.ObservationNoise` (default).
    """
    from llt_jax._markers import shoe_template
    from training.data.session import build_session
    from training.sim.observe import ObservationNoise, sample_rig

    ss = seed if isinstance(seed, np.random.SeedSequence) else np.random.SeedSequence(int(seed))
    motion_ss, camera_ss = ss.spawn(2)
    motion = simulate_motion(np.random.default_rng(motion_ss), minutes, fps, plan=plan)
    rng = np.random.default_rng(camera_ss)
    template = shoe_template(motion.subject["foot_length"], motion.subject["ankle_height"], rng)
    rig = sample_rig(rng)
    noise = ObservationNoise() if noise is None else noise
    source = {
        "generator": "training.sim.simulator",
        "simulator_version": SIMULATOR_VERSION,
        "entropy": str(ss.entropy),
        "spawn_key": list(ss.spawn_key),
        "minutes": float(minutes),
        "fps": float(fps),
        "noise": dataclasses.asdict(noise),
        **({"plan": [list(p) for p in plan]} if plan is not None else {}),
        **(source_extra or {}),
    }
    return build_session(
        motion, rig, template, rng, smoothing_window=smoothing_window, source=source, noise=noise
    )


def iter_sessions(
    minutes: float,
    seed: int,
    fps: float = 25.0,
    sessions: int = 1,
    smoothing_window: int = 0,
    noise: Any = None,
) -> Iterator[dict[str, np.ndarray]]:
    """`sessions` sessions totalling `minutes`, one at a time; session i uses child i of `seed`."""
    if sessions < 1:
        raise ValueError(f"sessions must be >= 1, got {sessions}")
    if minutes <= 0:
        raise ValueError(f"minutes must be positive, got {minutes}")
    children = np.random.SeedSequence(int(seed)).spawn(sessions)
    for i, child in enumerate(children):
        extra = {"seed": int(seed), "session_index": i, "sessions": sessions}
        yield simulate_session(child, minutes / sessions, fps, smoothing_window, noise, extra)


def simulate_sessions(
    minutes: float,
    seed: int,
    fps: float = 25.0,
    sessions: int = 1,
    smoothing_window: int = 0,
    noise: Any = None,
) -> list[dict[str, np.ndarray]]:
    """A list of validated session dicts (see `iter_sessions`); same seed, same arrays."""
    return list(iter_sessions(minutes, seed, fps, sessions, smoothing_window, noise))
