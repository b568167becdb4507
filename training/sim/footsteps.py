"""Where and when the feet land, and how they move between footholds.

`plan_footsteps` walks along the trunk path (one Python iteration per footstep), placing alternating
footholds with cadence and step length following the commanded speed (`Footsteps`);
`feet_trajectories` turns them into per-frame foot poses and ground-truth contact, vectorised over
frames: stance fixed on the floor, heel rocker after heel strike about the back of the heel (`HEEL_X`),
toe rocker before toe off about the toe tip (`TOE_X`), minimum-jerk swing with lift.
Batching: numpy over frames; float64.
"""

from __future__ import annotations

import math
from typing import Any, NamedTuple

import numpy as np

from training.sim.commands import Commands
from training.sim.subject import cadence

# Sole points of the rigid shoe, as fractions of the shoe length ahead of the ankle joint (on the floor
# when flat): the heel rocker turns about the back of the heel, the toe rocker about the toe tip.
HEEL_X, TOE_X = -0.25, 0.75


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


def _minjerk(s: np.ndarray) -> np.ndarray:
    s = np.clip(s, 0.0, 1.0)
    return s**3 * (10.0 - 15.0 * s + 6.0 * s * s)


def _smoothstep(s: np.ndarray) -> np.ndarray:
    s = np.clip(s, 0.0, 1.0)
    return s * s * (3.0 - 2.0 * s)


def _foot_pose(x, y, z, yaw, pitch) -> np.ndarray:
    """(..., 4, 4) foot poses: yaw about z, then pitch (+ = toes up) about the foot's y axis.

    Closed form rather than `make_transform(rpy_matrix(yaw, -pitch, 0), ...)`: that product gives the same
    values but +0.0 where this gives -0.0 (a flat foot's zero entries), and sessions are kept bit for bit.
    """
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
