"""Choosing one candidate per marker: the previous frame, the template's distances, or invisible.

Two candidates for one marker are resolved by the marker's last position and by the template's
distances to the shoe's other markers, or the marker is reported invisible (`ambiguous`): a missing
marker costs a planar fit, a wrong one a wrong foot pose. With a template, markers whose distances
disagree with it are dropped, and a marker that moved faster than a foot can is dropped. Arrays are per
frame, (2, 3, ...) in (foot, marker) order.
"""

from __future__ import annotations

import numpy as np

from .._markers import MARKERS_SHAPE, N_MARKERS_TOTAL, VISIBLE_SHAPE
from ._candidates import Candidate
from ._config import DetectorConfig, DetectorState


def choose(
    cands: list[Candidate], state: DetectorState, t: float, template, cfg: DetectorConfig
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(markers (2, 3, 3), visible (2, 3), pixels (2, 3, 2), ambiguous (2, 3)) of the frame at time t."""
    markers = np.zeros(MARKERS_SHAPE)
    visible = np.zeros(VISIBLE_SHAPE, bool)
    pixels = np.full((*VISIBLE_SHAPE, 2), np.nan)
    ambiguous = np.zeros(VISIBLE_SHAPE, bool)
    by_label: list[list[Candidate]] = [[] for _ in range(N_MARKERS_TOTAL)]
    for c in cands:
        by_label[c.label].append(c)
    for label, group in enumerate(by_label):
        f, k = divmod(label, 3)
        if not group:
            continue
        if len(group) > 1:
            group = _resolve(group, f, k, by_label, state, t, template, cfg)
            if len(group) != 1:
                ambiguous[f, k] = True
                continue
        markers[f, k], pixels[f, k], visible[f, k] = group[0].point, group[0].uv, True
    if template is not None:
        _check_geometry(markers, visible, pixels, np.asarray(template, np.float64), cfg)
    # a marker that moved faster than any foot can, with no way to confirm it, is dropped
    dt = t - state.last_time
    jump = np.linalg.norm(markers - state.last_position, axis=-1)
    recent = dt <= cfg.memory_s
    too_far = visible & recent & (jump > cfg.max_speed * np.maximum(dt, 1e-3) + 3 * cfg.marker_radius)
    visible &= ~too_far
    pixels[too_far] = np.nan
    markers[~visible] = 0.0
    return markers, visible, pixels, ambiguous


def _resolve(group, f, k, by_label, state, t, template, cfg) -> list[Candidate]:
    """Pick the one candidate that agrees with the previous frame and the template, if exactly one does."""
    score = np.zeros(len(group))
    informative = False
    dt = t - state.last_time[f, k]
    if dt <= cfg.memory_s and np.all(np.isfinite(state.last_position[f, k])):
        reach = cfg.max_speed * max(dt, 1e-3) + 3 * cfg.marker_radius
        d = np.array([np.linalg.norm(c.point - state.last_position[f, k]) for c in group])
        score += d / reach
        informative = True
    if template is not None:
        tmpl = np.asarray(template, np.float64)[f]
        for j in range(3):
            others = by_label[3 * f + j]
            if j == k or len(others) != 1:
                continue
            want = np.linalg.norm(tmpl[k] - tmpl[j])
            d = np.array([abs(np.linalg.norm(c.point - others[0].point) - want) for c in group])
            score += d / cfg.template_tol
            informative = True
    if not informative:
        return group
    order = np.argsort(score)
    best, second = score[order[0]], score[order[1]]
    if best < 1.0 and second > 2.0 * best + 0.25:  # a clear winner, in reach
        return [group[order[0]]]
    return group


def _check_geometry(markers, visible, pixels, template, cfg) -> None:
    """Drop markers whose distances to the other markers of their shoe disagree with the template."""
    for f in range(2):
        seen = np.flatnonzero(visible[f])
        if len(seen) < 2:
            continue
        want = np.linalg.norm(template[f][:, None] - template[f][None], axis=-1)
        have = np.linalg.norm(markers[f][:, None] - markers[f][None], axis=-1)
        bad = (np.abs(have - want) > cfg.template_tol) & visible[f][:, None] & visible[f][None]
        if not bad.any():
            continue
        if len(seen) == 3:
            votes = bad.sum(1)
            if votes.max() == 2 and (votes == 2).sum() == 1:  # one marker disagrees with both others
                drop = [int(np.argmax(votes))]
            else:
                drop = list(seen)
        else:
            drop = list(seen)  # two markers that disagree: no way to tell which one is wrong
        for k in drop:
            visible[f, k] = False
            pixels[f, k] = np.nan
