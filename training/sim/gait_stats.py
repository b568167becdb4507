"""Gait statistics of a simulated motion, measured as ../shared/data/bandai-walk/GAIT-STATS.md measures
the real clips.

`measure_gait(motion, stride_segments=(STRAIGHT,)) -> dict`: speed, cadence, step length and width,
stance and double support, swing heights, foot pitch at the gait events, toe-out, pelvis bob, sway and
yaw sway, feet from the pelvis, turn rates and sharp turns, each as [median, p5, p95]. The tests compare
these with the real clips' ranges. Batching: numpy over frames.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from training.sim.commands import STRAIGHT, TURN_LEFT, TURN_RIGHT
from training.sim.footsteps import TOE_X
from training.sim.simulator import Motion


def _box(x: np.ndarray, width: int) -> np.ndarray:
    """Moving average over `width` samples, the edges padded with the end values."""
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
    like the real `walk` clips). Heading psi is the pelvis yaw; psi_bar its 1 s box average. Returns
    `speed`, `cadence`, `step_length`, `step_width`, `stance_fraction`, `double_support`, `toe_peak` and
    `ankle_peak` (swing heights above the flat-foot height), `pitch_hs`, `pitch_to`, `pitch_range`
    (degrees), `toe_out_left`, `toe_out_right`, `bob`, `sway`, `yaw_sway` (degrees), `ankle_from_pelvis`
    (per foot x, y, z in the heading frame), `raw_turn_rate_straight`, `yaw_rate_straight` (deg/s, moving
    straight frames), `sharp_turns` (count; angle, peak rate, time above 15 deg/s per sharp-turn segment)
    and `strides` (the count).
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
