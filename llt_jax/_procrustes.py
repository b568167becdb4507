"""Foot poses from the markers seen on each shoe (paper section 3.2.1).

Three visible markers: weighted least-squares rigid fit (Kabsch / Procrustes). Two visible markers: the
paper's planar fit, a rigid motion parallel to the floor (rotation only about the floor normal, no twist).
Fewer, or a degenerate or implausible set: the foot is invisible (`fit_kind = 0`).

Batching: every function broadcasts over leading `(*batch,)` axes before the foot axis. Shapes follow
DESIGN.md ("Data contracts"): markers (*batch, 2, 3, 3), marker_visible (*batch, 2, 3), template
(2, 3, 3) or (*batch, 2, 3, 3), floor_normal_camera (3,) or (*batch, 3).

Why not an SVD: a batched 3x3 SVD costs about as much as roma's on these CPUs, and its gradient is NaN
when singular values repeat (which three coplanar markers make likely). Instead the rotation is Horn's
unit quaternion, the top eigenvector of a 4x4 symmetric matrix, found by repeated squaring of the
matrix shifted to be positive semi-definite. Every operation is elementwise over the batch (structure of
arrays), so XLA fuses the whole fit into one loop; there is no Python loop over frames and no branch:
both fits are computed and selected with `where`, on inputs made safe beforehand (double-`where`), so
values and gradients stay finite for every input, NaN coordinates included.
"""

from __future__ import annotations

from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax import Array
from jax.typing import ArrayLike

from kinematics.geometry import (
    floor_frame,
    rot6d_from_matrix,
    rot_z,
    safe_div,
    soa_cross,
    soa_dot,
    soa_floor_axes,
    soa_matrix_from_quat,
    soa_matTvec,
    soa_matvec,
    soa_sub,
)

from ._markers import (
    DEFAULT_LAYOUT,
    MARKERS_SHAPE,
    N_FEET,
    VISIBLE_SHAPE,
    MarkerLayout,
    shape_text,
    shoe_template,
)

# Repeated squarings of the shifted Horn matrix: the sub-dominant eigenvector decays as
# ratio^(2^k); 12 squarings reach float precision for marker triangles down to ~1 % aspect ratio.
_SQUARINGS = 12


class FootFit(NamedTuple):
    """Fitted foot poses, foot frame -> camera frame (DESIGN.md)."""

    R_camera_foot: Array
    """Shape: (*batch, 2, 3, 3). Identity where the foot is invisible."""
    t_camera_foot: Array
    """Shape: (*batch, 2, 3), metres. Zero where the foot is invisible."""
    fit_kind: Array
    """Shape: (*batch, 2) int8. 2 = 3D fit (3 markers), 1 = planar fit (2 markers), 0 = invisible."""
    rms_residual: Array
    """Shape: (*batch, 2), metres: RMS distance of the visible markers from the fitted template; 0 if invisible."""


def _weighted_mean(p, w, W_inv):
    return tuple(sum(w[k] * p[k][i] for k in range(3)) * W_inv for i in range(3))


def _quat_rotation(a, b, w, W_inv):
    """Weighted least-squares rotation taking points a onto b (Horn 1987) as the top eigenvector of a
    4x4 symmetric matrix, by repeated squaring. a, b: 3 markers of 3-vectors; w: 3 weights."""
    a_bar = _weighted_mean(a, w, W_inv)
    b_bar = _weighted_mean(b, w, W_inv)
    ac, bc = _barrier(([soa_sub(a[k], a_bar) for k in range(3)], [soa_sub(b[k], b_bar) for k in range(3)]))
    S = [[sum(w[k] * ac[k][i] * bc[k][j] for k in range(3)) for j in range(3)] for i in range(3)]
    (Sxx, Sxy, Sxz), (Syx, Syy, Syz), (Szx, Szy, Szz) = S
    # Shift by an upper bound of the spectral radius, (|a|^2 + |b|^2) / 2 >= nuclear norm of S, so the
    # matrix is positive semi-definite and its top eigenvalue is the one of largest magnitude.
    shift = 0.5 * sum(w[k] * (soa_dot(ac[k], ac[k]) + soa_dot(bc[k], bc[k])) for k in range(3))
    (Sxx, Sxy, Sxz, Syx, Syy, Syz, Szx, Szy, Szz), shift = _barrier(
        ((Sxx, Sxy, Sxz, Syx, Syy, Syz, Szx, Szy, Szz), shift)
    )
    m = {
        (0, 0): Sxx + Syy + Szz + shift,
        (0, 1): Syz - Szy,
        (0, 2): Szx - Sxz,
        (0, 3): Sxy - Syx,
        (1, 1): Sxx - Syy - Szz + shift,
        (1, 2): Sxy + Syx,
        (1, 3): Szx + Sxz,
        (2, 2): -Sxx + Syy - Szz + shift,
        (2, 3): Syz + Szy,
        (3, 3): -Sxx - Syy + Szz + shift,
    }

    def get(mm, i, j):
        return mm[(i, j)] if i <= j else mm[(j, i)]

    keys = tuple(m)

    def square(_, carry):
        # Scale by the old trace (cheap to recompute per entry) so the entries stay near one.
        mm = dict(zip(keys, carry, strict=True))
        inv = safe_div(1.0, mm[(0, 0)] + mm[(1, 1)] + mm[(2, 2)] + mm[(3, 3)])
        mm = {k: v * inv for k, v in mm.items()}
        return tuple(sum(get(mm, i, k) * get(mm, k, j) for k in range(4)) for (i, j) in keys)

    # A loop, not an unrolled graph: each squaring is one fused pass over the batch.
    carry = _barrier(tuple(m[k] for k in keys))
    m = dict(zip(keys, jax.lax.fori_loop(0, _SQUARINGS, square, carry), strict=True))
    # m ~ q q^T now: the column with the largest diagonal entry (>= 1/4 of the trace) is along q.
    q = [get(m, i, 0) for i in range(4)]
    best = m[(0, 0)]
    for j in range(1, 4):
        better = m[(j, j)] > best
        best = jnp.where(better, m[(j, j)], best)
        q = [jnp.where(better, get(m, i, j), q[i]) for i in range(4)]
    inv = jax.lax.rsqrt(jnp.maximum(sum(c * c for c in q), 1e-30))
    return _barrier(tuple(c * inv for c in q))


def _refine_rotation(q, a, b, w, W_inv):
    """One Gauss-Newton step on SO(3) from R: R exp([omega]x) with (tr(C) I - C) omega = sum w a x (R^T b),
    C = sum w a a^T on centred points. Recovers the precision the 4x4 eigen-solve loses in float32."""
    R = soa_matrix_from_quat(q)
    a_bar = _weighted_mean(a, w, W_inv)
    b_bar = _weighted_mean(b, w, W_inv)
    ac = [soa_sub(a[k], a_bar) for k in range(3)]
    rb = [soa_matTvec(R, soa_sub(b[k], b_bar)) for k in range(3)]
    ac, rb = _barrier((ac, rb))
    g = [sum(w[k] * c[i] for k, c in enumerate(soa_cross(ac[k], rb[k]) for k in range(3))) for i in range(3)]
    C = [[sum(w[k] * ac[k][i] * ac[k][j] for k in range(3)) for j in range(3)] for i in range(3)]
    tr = C[0][0] + C[1][1] + C[2][2]
    H = [[(tr if i == j else 0.0) - C[i][j] for j in range(3)] for i in range(3)]
    # Symmetric 3x3 solve by the adjugate.
    adj = [
        [
            H[1][1] * H[2][2] - H[1][2] * H[2][1],
            H[0][2] * H[2][1] - H[0][1] * H[2][2],
            H[0][1] * H[1][2] - H[0][2] * H[1][1],
        ],
        [
            H[1][2] * H[2][0] - H[1][0] * H[2][2],
            H[0][0] * H[2][2] - H[0][2] * H[2][0],
            H[0][2] * H[1][0] - H[0][0] * H[1][2],
        ],
        [
            H[1][0] * H[2][1] - H[1][1] * H[2][0],
            H[0][1] * H[2][0] - H[0][0] * H[2][1],
            H[0][0] * H[1][1] - H[0][1] * H[1][0],
        ],
    ]
    det = H[0][0] * adj[0][0] + H[0][1] * adj[1][0] + H[0][2] * adj[2][0]
    inv_det = safe_div(1.0, det, eps=1e-30)
    om = _barrier([sum(adj[i][j] * g[j] for j in range(3)) * inv_det for i in range(3)])
    # q <- q (1, om / 2), renormalised: the update stays on the unit sphere, so R stays orthonormal.
    qw, qx, qy, qz = q
    hx, hy, hz = 0.5 * om[0], 0.5 * om[1], 0.5 * om[2]
    q = (
        qw - qx * hx - qy * hy - qz * hz,
        qx + qw * hx + qy * hz - qz * hy,
        qy + qw * hy + qz * hx - qx * hz,
        qz + qw * hz + qx * hy - qy * hx,
    )
    inv = jax.lax.rsqrt(sum(c * c for c in q))
    return soa_matrix_from_quat(_barrier(tuple(c * inv for c in q)))


def _planar_fit(a, b, w, W_inv, F):
    """Rigid motion about the floor normal taking a (foot frame) onto b (camera frame).

    The foot is flat (its z axis along the normal, no twist): R = F R_z(phi). In floor coordinates this
    is a 2D Procrustes problem in the plane plus a height offset, both closed form. F: the floor frame's
    columns (x, y, n) in the camera.
    """
    Fm = tuple(tuple(F[j][i] for j in range(3)) for i in range(3))  # rows: F as a matrix
    b_floor = [soa_matTvec(Fm, b[k]) for k in range(3)]
    a_bar = _weighted_mean(a, w, W_inv)
    b_bar = _weighted_mean(b_floor, w, W_inv)
    ac = [soa_sub(a[k], a_bar) for k in range(3)]
    bc = [soa_sub(b_floor[k], b_bar) for k in range(3)]
    C = sum(w[k] * (ac[k][0] * bc[k][0] + ac[k][1] * bc[k][1]) for k in range(3))
    D = sum(w[k] * (ac[k][0] * bc[k][1] - ac[k][1] * bc[k][0]) for k in range(3))
    # cos and sin of the best angle atan2(D, C), without trigonometry; angle 0 where undefined.
    r_sq = C * C + D * D
    tiny = r_sq <= 1e-30
    inv = jax.lax.rsqrt(jnp.where(tiny, 1.0, r_sq))
    c, s = _barrier((jnp.where(tiny, 1.0, C * inv), jnp.where(tiny, 0.0, D * inv)))
    tau = (
        b_bar[0] - (c * a_bar[0] - s * a_bar[1]),
        b_bar[1] - (s * a_bar[0] + c * a_bar[1]),
        b_bar[2] - a_bar[2],
    )
    # R = F R_z(phi): columns F_x c + F_y s, -F_x s + F_y c, F_z.
    col0 = tuple(F[0][i] * c + F[1][i] * s for i in range(3))
    col1 = tuple(-F[0][i] * s + F[1][i] * c for i in range(3))
    R = tuple((col0[i], col1[i], F[2][i]) for i in range(3))
    t = soa_matvec(Fm, tau)
    return R, t


def _touch(v: Array, i: Array) -> Array:
    """`v`, unchanged, written so that XLA cannot prove it is loop-invariant."""
    if jnp.issubdtype(v.dtype, jnp.floating):
        return v + jnp.zeros((), v.dtype) * i.astype(v.dtype)
    if v.dtype == jnp.bool_:
        return v | (i > 1_000_000)
    return v + (i > 1_000_000).astype(v.dtype)


def _materialize_impl(tree):
    leaves = jax.tree_util.tree_leaves(tree)
    first = leaves[0].reshape(-1)[0]
    start = (first != first).astype(jnp.int32)  # 0 unless NaN: the loop is the identity either way

    def body(carry):
        i, t = carry
        return i + 1, jax.tree_util.tree_map(lambda v: _touch(v, i), t)

    return jax.lax.while_loop(lambda carry: carry[0] < 1, body, (start, tree))[1]


@jax.custom_vjp
def _barrier(tree):
    """Materialise `tree` (an identity with an identity derivative).

    XLA on the CPU fuses a cheap shared producer into every consumer, so without this each of the
    fit's output entries recomputes the whole fit (about 10x the work). `lax.optimization_barrier` does
    not stop that; a while loop whose trip count XLA cannot know does, because loop carries are
    materialised.
    """
    return _materialize_impl(tree)


def _barrier_fwd(tree):
    return _materialize_impl(tree), None


def _barrier_bwd(_, g):
    return (g,)


_barrier.defvjp(_barrier_fwd, _barrier_bwd)


def _sq_dist(u, v):
    d = soa_sub(u, v)
    return soa_dot(d, d)


def _height_sq(p):
    """Squared smallest height of the triangle p (zero for collinear points)."""
    c = soa_cross(soa_sub(p[1], p[0]), soa_sub(p[2], p[0]))
    longest = jnp.maximum(jnp.maximum(_sq_dist(p[0], p[1]), _sq_dist(p[0], p[2])), _sq_dist(p[1], p[2]))
    return safe_div(soa_dot(c, c), longest)


@partial(jax.jit, static_argnames=("max_residual", "min_separation"))
def fit_feet(
    markers: ArrayLike,
    marker_visible: ArrayLike,
    template: ArrayLike,
    floor_normal_camera: ArrayLike,
    weights: ArrayLike | None = None,
    *,
    max_residual: float = 0.05,
    min_separation: float = 0.01,
) -> FootFit:
    """Fit each foot's pose to the markers seen on its shoe.

    Args:
      markers: (*batch, 2, 3, 3) marker positions in the camera frame, metres (values of invisible
        markers are ignored, NaN included).
      marker_visible: (*batch, 2, 3) bool.
      template: (2, 3, 3) or (*batch, 2, 3, 3) marker positions in each foot's frame.
      floor_normal_camera: (3,) or (*batch, 3) the floor's up direction in the camera frame (used by the
        planar fit, which keeps the foot flat on planes parallel to the floor).
      weights: optional (*batch, 2, 3) non-negative marker weights (e.g. inverse depth variance); uniform
        when omitted. A zero weight hides the marker.
      max_residual: a visible marker farther than this (metres) from the fitted template makes the foot
        invisible.
      min_separation: markers closer than this (metres), or three markers whose triangle height is
        below it, are degenerate and make the foot invisible.

    Returns:
      `FootFit`; everything finite for every input, with finite gradients with respect to `markers`.
    """
    # Over 80 lines on purpose: one structure-of-arrays program (validity, the 3-marker Kabsch, the 2-marker
    # planar fit, the residual check, the choice), each section marked, sharing the per-marker arrays.
    markers = jnp.asarray(markers)
    dtype = markers.dtype if jnp.issubdtype(markers.dtype, jnp.floating) else jnp.float32
    markers = markers.astype(dtype)
    assert markers.ndim >= 3 and markers.shape[-3:] == MARKERS_SHAPE, (
        f"markers must be {shape_text('*batch', *MARKERS_SHAPE)}, got {markers.shape}"
    )
    shape = markers.shape[:-2]  # (*batch, 2): the batch of feet
    # Structure of arrays: marker k, coordinate i -> an array over (*batch, 2).
    m = jnp.moveaxis(markers, (-2, -1), (0, 1))
    vis_all = jnp.moveaxis(jnp.broadcast_to(jnp.asarray(marker_visible, bool), (*shape, 3)), -1, 0)
    tm = jnp.moveaxis(jnp.broadcast_to(jnp.asarray(template, dtype), (*shape, 3, 3)), (-2, -1), (0, 1))
    nn = jnp.moveaxis(
        jnp.broadcast_to(jnp.asarray(floor_normal_camera, dtype)[..., None, :], (*shape, 3)), -1, 0
    )
    if weights is None:
        w_user = [jnp.ones(shape, dtype)] * 3
    else:
        wu = jnp.moveaxis(jnp.broadcast_to(jnp.asarray(weights, dtype), (*shape, 3)), -1, 0)
        w_user = [wu[k] for k in range(3)]

    a = [tuple(tm[k, i] for i in range(3)) for k in range(3)]
    F = soa_floor_axes(tuple(nn[i] for i in range(3)))

    # --- validity from the inputs alone (no gradients flow through these booleans) ---
    finite = [jnp.isfinite(m[k, 0]) & jnp.isfinite(m[k, 1]) & jnp.isfinite(m[k, 2]) for k in range(3)]
    any_bad = (vis_all[0] & ~finite[0]) | (vis_all[1] & ~finite[1]) | (vis_all[2] & ~finite[2])
    vis = [vis_all[k] & (w_user[k] > 0) for k in range(3)]
    count = vis[0].astype(jnp.int32) + vis[1].astype(jnp.int32) + vis[2].astype(jnp.int32)
    # Invisible coordinates never reach arithmetic (double-where: NaN-free values and gradients).
    b = [tuple(jnp.where(vis[k], m[k, i], 0.0) for i in range(3)) for k in range(3)]

    min_sq = min_separation**2
    pairs = ((1, 2), (0, 2), (0, 1))  # the pair that excludes marker k
    d_b = [_sq_dist(b[i], b[j]) for i, j in pairs]
    d_a = [_sq_dist(a[i], a[j]) for i, j in pairs]
    ok3 = (
        (count == 3)
        & (jnp.minimum(jnp.minimum(d_b[0], d_b[1]), d_b[2]) >= min_sq)
        & (_height_sq(b) >= min_sq)
        & (_height_sq(a) >= min_sq)
    )
    # Two visible markers: the pair that excludes the hidden one; it must be apart in 3D and in the plane.
    b_floor = [(soa_dot(b[k], F[0]), soa_dot(b[k], F[1])) for k in range(3)]

    def plane_sq(p, i, j):
        return (p[i][0] - p[j][0]) ** 2 + (p[i][1] - p[j][1]) ** 2

    ok2 = jnp.zeros(shape, bool)
    for k, (i, j) in enumerate(pairs):
        ok_pair = (
            (d_b[k] >= min_sq)
            & (d_a[k] >= min_sq)
            & (plane_sq(b_floor, i, j) >= min_sq)
            & (plane_sq(a, i, j) >= min_sq)
        )
        ok2 = ok2 | (~vis[k] & vis[i] & vis[j] & ok_pair)
    ok3 = ok3 & ~any_bad
    ok2 = ok2 & (count == 2) & ~any_bad
    ok = ok3 | ok2

    # --- safe inputs: a foot that cannot be fitted is replaced by its own template (identity fit) ---
    b_safe = [tuple(jnp.where(ok, b[k][i], a[k][i]) for i in range(3)) for k in range(3)]
    w = [jnp.where(ok, jnp.where(vis[k], w_user[k], 0.0), 1.0) for k in range(3)]
    W_inv = safe_div(1.0, w[0] + w[1] + w[2])
    # Fit relative to one visible marker: differences of nearby float32 coordinates are exact, so the
    # centring that follows loses no precision to the camera distance (7x smaller rotation error).
    origin = tuple(
        jnp.where(vis[0] | ~ok, b_safe[0][i], jnp.where(vis[1], b_safe[1][i], b_safe[2][i])) for i in range(3)
    )
    b_rel = [soa_sub(b_safe[k], origin) for k in range(3)]
    b_rel, origin, w, W_inv, F, ok, ok3, vis, count = _barrier(
        (b_rel, origin, w, W_inv, F, ok, ok3, vis, count)
    )

    R3 = _refine_rotation(_quat_rotation(a, b_rel, w, W_inv), a, b_rel, w, W_inv)
    a_bar = _weighted_mean(a, w, W_inv)
    t3 = soa_sub(_weighted_mean(b_rel, w, W_inv), soa_matvec(R3, a_bar))
    R2, t2 = _planar_fit(a, b_rel, w, W_inv, F)
    R = tuple(tuple(jnp.where(ok3, R3[i][j], R2[i][j]) for j in range(3)) for i in range(3))
    t_rel = tuple(jnp.where(ok3, t3[i], t2[i]) for i in range(3))
    R, t_rel = _barrier((R, t_rel))

    # --- plausibility: every visible marker within max_residual of the fitted template ---
    res = [
        jnp.where(
            vis[k] & ok,
            _sq_dist(tuple(x + y for x, y in zip(soa_matvec(R, a[k]), t_rel, strict=True)), b_rel[k]),
            0.0,
        )
        for k in range(3)
    ]
    ok = ok & (jnp.maximum(jnp.maximum(res[0], res[1]), res[2]) <= max_residual**2)
    mean_sq = (res[0] + res[1] + res[2]) / jnp.maximum(count, 1).astype(dtype)
    rms = jnp.where(ok, jnp.sqrt(jnp.where(ok, mean_sq, 1.0)), 0.0)
    ok, rms = _barrier((ok, rms))

    t = tuple(t_rel[i] + origin[i] for i in range(3))
    kind = jnp.where(ok, jnp.where(ok3, 2, 1), 0).astype(jnp.int8)
    eye = ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0))
    R_out = jnp.stack(
        [jnp.stack([jnp.where(ok, R[i][j], eye[i][j]) for j in range(3)], -1) for i in range(3)], -2
    )
    t_out = jnp.stack([jnp.where(ok, t[i], 0.0) for i in range(3)], -1)
    return FootFit(R_out.astype(dtype), t_out.astype(dtype), kind, rms.astype(dtype))


def features_from_fit(fit: FootFit, floor_normal_camera: ArrayLike | None = None) -> tuple[Array, Array]:
    """The LLT's per-foot features: translation (3) and the 6D rotation (6), zero where invisible.

    With `floor_normal_camera` the pose is first expressed in the camera's floor frame (x forward, y left,
    z up; see `floor_frame`), which removes the waist's pitch and roll from the features.

    Returns features (*batch, 2, 9) and visible (*batch, 2) bool.
    """
    R, t = fit.R_camera_foot, fit.t_camera_foot
    if floor_normal_camera is not None:
        n = jnp.asarray(floor_normal_camera, R.dtype)
        F = jnp.broadcast_to(floor_frame(n)[..., None, :, :], R.shape)
        Ft = jnp.swapaxes(F, -1, -2)
        R = Ft @ R
        t = jnp.einsum("...ij,...j->...i", Ft, t)
    visible = fit.fit_kind > 0
    feats = jnp.concatenate([t, rot6d_from_matrix(R)], -1)
    return jnp.where(visible[..., None], feats, 0.0), visible


class TemplateCalibration(NamedTuple):
    """Result of `calibrate_template`."""

    template: Array
    """Shape: (2, 3, 3): marker positions in each foot's frame."""
    T_camera_foot: Array
    """Shape: (2, 4, 4): the standing foot poses in the camera frame."""
    floor_normal_camera: Array
    """Shape: (3,): the mean floor normal over the segment."""
    frames_used: Array
    """Shape: (2, 3) int: frames in which each marker was seen."""


def _calibration_inputs(
    markers: ArrayLike, marker_visible: ArrayLike, where: str
) -> tuple[np.ndarray, np.ndarray]:
    """Markers (T, 2, 3, 3) float64 and their visibility (T, 2, 3) (False where not finite), checked."""
    markers = np.asarray(markers, np.float64)
    if markers.ndim != 4 or markers.shape[1:] != MARKERS_SHAPE:
        raise ValueError(
            f"{where}: markers must have shape {shape_text('T', *MARKERS_SHAPE)}, got {tuple(markers.shape)}"
        )
    visible = np.asarray(marker_visible, bool)
    if visible.shape != markers.shape[:3]:
        raise ValueError(
            f"{where}: marker_visible must have shape {tuple(markers.shape[:3])}, got {visible.shape}"
        )
    return markers, visible & np.all(np.isfinite(markers), -1)


def _flat_foot_fit(points: np.ndarray, normal: np.ndarray, nominal: np.ndarray):
    """The flat-foot pose that carries the nominal shoe onto measured markers: z along the floor normal,
    the yaw by a 2-D Procrustes fit in the floor plane, the ankle where the nominal shoe puts it.

    points (..., 2, 3, 3) camera frame; normal (..., 3) unit; nominal (2, 3, 3) foot frame. Returns the
    foot axes F (..., 2, 3, 3) (columns x, y, z in the camera frame), the ankle (..., 2, 3), the markers
    in that foot frame (..., 2, 3, 3), and the flatness (..., 2): how far the measured marker heights
    above the floor are from the flat nominal shoe's (metres, summed over the markers)."""
    F0 = np.asarray(floor_frame(normal), np.float64)[..., None, :, :]  # any floor basis, z = n
    mean = points.mean(-2, keepdims=True)
    q = np.einsum("...ji,...kj->...ki", F0, points - mean)  # measured, in the floor basis
    p = nominal - nominal.mean(-2, keepdims=True)  # nominal, in the flat foot frame
    cross = np.sum(p[..., 0] * q[..., 1] - p[..., 1] * q[..., 0], -1)
    dot = np.sum(p[..., 0] * q[..., 0] + p[..., 1] * q[..., 1], -1)
    F = F0 @ np.asarray(rot_z(np.arctan2(cross, dot)), np.float64)
    ankle = mean[..., 0, :] - np.einsum("...ij,...j->...i", F, nominal.mean(-2))
    template = np.einsum("...ji,...kj->...ki", F, points - ankle[..., None, :])
    return F, ankle, template, np.abs(q[..., 2] - p[..., 2]).sum(-1)


def _calibration(template, F, ankle, normal, counts) -> TemplateCalibration:
    T = np.tile(np.eye(4), (2, 1, 1))
    T[:, :3, :3], T[:, :3, 3] = F, ankle
    return TemplateCalibration(
        jnp.asarray(template, jnp.float32),
        jnp.asarray(T, jnp.float32),
        jnp.asarray(normal, jnp.float32),
        jnp.asarray(counts),
    )


def calibrate_template(
    markers: ArrayLike,
    marker_visible: ArrayLike,
    floor_normal_camera: ArrayLike,
    *,
    layout: MarkerLayout = DEFAULT_LAYOUT,
    foot_length: float = 0.26,
    ankle_height: float = 0.09,
    min_frames: int = 3,
) -> TemplateCalibration:
    """The marker template of each foot from a standing segment (the paper's initial state, section 3.2.1).

    The user stands still with both feet flat. Each marker's position is the median over the frames in
    which it was seen (robust to missing frames and outliers). The foot frame is then the flat-foot pose
    that best carries the layout's nominal markers (`shoe_template(foot_length, ankle_height, layout)`)
    onto the measured ones: z along the floor normal, the yaw about it by a least-squares fit in the floor
    plane, and the origin (the ankle joint, which no camera sees) where the nominal shoe puts it. The
    template is the measured markers in that frame, so the marker distances are the measured ones.

    Host-side (called once; not jitted). Raises ValueError naming the foot and marker seen in fewer than
    `min_frames` frames.

    Args:
      markers: (T, 2, 3, 3) camera-frame marker positions over the standing segment.
      marker_visible: (T, 2, 3) bool.
      floor_normal_camera: (3,) or (T, 3).
      layout: the marker layout on the shoes; `foot_length`, `ankle_height`: the nominal shoe (metres).
    """
    markers, visible = _calibration_inputs(markers, marker_visible, "calibrate_template")
    counts = visible.sum(0)
    for foot in range(2):
        for k in range(3):
            if int(counts[foot, k]) < min_frames:
                raise ValueError(
                    f"calibrate_template: {('left', 'right')[foot]} foot marker {k} "
                    f"({layout.names[k]}) was seen in {int(counts[foot, k])} of {markers.shape[0]} frames; "
                    f"need at least {min_frames}. Stand still with both shoes in view for the first seconds."
                )
    med = np.nanmedian(np.where(visible[..., None], markers, np.nan), axis=0)  # (2, 3, 3)
    n = np.asarray(floor_normal_camera, np.float64)
    n = n.mean(0) if n.ndim == 2 else n
    n = n / np.linalg.norm(n)
    nominal = shoe_template(foot_length, ankle_height, layout=layout)
    F, ankle, template, _ = _flat_foot_fit(med, n, nominal)
    return _calibration(template, F, ankle, n, counts)


def calibrate_template_walking(
    markers: ArrayLike,
    marker_visible: ArrayLike,
    floor_normal_camera: ArrayLike,
    *,
    layout: MarkerLayout = DEFAULT_LAYOUT,
    foot_length: float = 0.26,
    ankle_height: float = 0.09,
    flat_fraction: float = 0.2,
    min_frames: int = 10,
) -> TemplateCalibration:
    """The marker template from walking frames, for a shoe whose markers were not all seen standing.

    The markers of a shoe are rigid, so every frame in which all three were seen holds the template, up to
    the foot's pose. Each such frame is fitted as `calibrate_template` fits a standing foot (the layout's
    nominal shoe, flat, yaw fitted in the floor plane); that is right where the foot is flat on the floor
    (stance), so the template is the median over the `flat_fraction` of frames whose marker heights above
    the floor best match the flat nominal shoe. Host-side. `T_camera_foot` is that of the flattest frame.
    Raises ValueError naming the foot with fewer than `min_frames` 3-marker frames.

    Args:
      markers: (T, 2, 3, 3) camera-frame marker positions over the recording.
      marker_visible: (T, 2, 3) bool.
      floor_normal_camera: (3,) or (T, 3).
    """
    markers, visible = _calibration_inputs(markers, marker_visible, "calibrate_template_walking")
    T = markers.shape[0]
    n = np.broadcast_to(np.asarray(floor_normal_camera, np.float64), (T, 3))
    n = n / np.linalg.norm(n, axis=-1, keepdims=True)
    nominal = shoe_template(foot_length, ankle_height, layout=layout)
    F, ankle, per_frame, flatness = _flat_foot_fit(np.where(visible[..., None], markers, 0.0), n, nominal)
    template, counts = np.zeros(MARKERS_SHAPE), np.zeros(VISIBLE_SHAPE, np.int64)
    F_best, ankle_best = np.zeros((N_FEET, 3, 3)), np.zeros((N_FEET, 3))  # foot axes and ankles
    for foot in range(2):
        full = np.flatnonzero(visible[:, foot].all(-1))
        if len(full) < min_frames:
            raise ValueError(
                f"calibrate_template_walking: the {('left', 'right')[foot]} shoe's three markers were seen "
                f"together in {len(full)} of {T} frames; need at least {min_frames}"
            )
        order = full[np.argsort(flatness[full, foot])]
        chosen = order[: max(min_frames, int(np.ceil(flat_fraction * len(full))))]
        template[foot] = np.median(per_frame[chosen, foot], axis=0)
        F_best[foot], ankle_best[foot] = F[order[0], foot], ankle[order[0], foot]
        counts[foot] = len(chosen)
    mean_n = n.mean(0)
    return _calibration(template, F_best, ankle_best, mean_n / np.linalg.norm(mean_n), counts)
