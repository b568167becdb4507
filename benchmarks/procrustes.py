"""Throughput and accuracy of the three-marker rigid fit.

Fits per second for 100k three-marker fits (50k frames x 2 feet, 2 mm marker noise): this project's jitted
`fit_feet`, roma's batched `rigid_points_registration` (torch, SVD) and a numpy SVD loop over 10k fits.
Accuracy: median rotation error of each against a float64 Kabsch reference on the same data. Every timing
is the median of several runs in this process. Ends with one JSON line.

    python benchmarks/procrustes.py [--fits 100000] [--repeats 7]
"""

from __future__ import annotations

import argparse
import json
import time

import jax
import jax.numpy as jnp
import numpy as np
import roma
import torch
from scipy.spatial.transform import Rotation

import llt_jax as L


def shoe_template() -> np.ndarray:
    left = np.array([[0.13, 0.0, 0.02], [0.05, 0.045, 0.03], [-0.06, 0.0, 0.05]], np.float32)
    return np.stack([left, left * np.array([1.0, -1.0, 1.0], np.float32)])


def kabsch64(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Float64 reference: the least-squares rotation taking a onto b, batched. (N, 3, 3) -> (N, 3, 3)."""
    ac = a - a.mean(-2, keepdims=True)
    bc = b - b.mean(-2, keepdims=True)
    H = np.einsum("nki,nkj->nij", ac, bc)
    U, _, Vt = np.linalg.svd(H)
    d = np.sign(np.linalg.det(np.einsum("nji,nkj->nik", Vt, U)))
    D = np.zeros_like(H)
    D[:, 0, 0] = 1.0
    D[:, 1, 1] = 1.0
    D[:, 2, 2] = d
    return np.einsum("nji,njk,nlk->nil", Vt, D, U)


def angle(Ra: np.ndarray, Rb: np.ndarray) -> np.ndarray:
    chord = np.linalg.norm(np.asarray(Ra, np.float64) - np.asarray(Rb, np.float64), axis=(-2, -1))
    return 2.0 * np.arcsin(np.clip(chord / (2.0 * np.sqrt(2.0)), 0.0, 1.0))


def timed(fn, repeats: int) -> float:
    fn()  # warm up (compilation)
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return float(np.median(times))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--fits", type=int, default=100_000, help="three-marker fits per timed call")
    parser.add_argument("--numpy-fits", type=int, default=10_000, help="fits for the numpy SVD loop")
    parser.add_argument("--repeats", type=int, default=7)
    args = parser.parse_args()

    rng = np.random.default_rng(0)
    frames = args.fits // 2
    template = shoe_template()
    R_true = Rotation.random(frames * 2, random_state=1).as_matrix().reshape(frames, 2, 3, 3)
    t_true = rng.normal(0.0, 0.3, (frames, 2, 3)) + np.array([0.0, 0.4, 0.7])
    markers = np.einsum("nfij,fkj->nfki", R_true, template) + t_true[:, :, None, :]
    markers = (markers + rng.normal(0.0, 0.002, markers.shape)).astype(np.float32)
    visible = np.ones((frames, *L.markers.VISIBLE_SHAPE), bool)
    up = np.array([0.0, -0.94, -0.34], np.float32)
    up /= np.linalg.norm(up)

    a_flat = np.broadcast_to(template, (frames, *L.markers.MARKERS_SHAPE)).reshape(-1, 3, 3)
    b_flat = markers.reshape(-1, 3, 3)
    reference = kabsch64(a_flat.astype(np.float64), b_flat.astype(np.float64))

    # --- ours ---
    m_dev, v_dev = jnp.asarray(markers), jnp.asarray(visible)
    ours_fn = lambda: jax.block_until_ready(L.fit_feet(m_dev, v_dev, template, up))
    ours_s = timed(ours_fn, args.repeats)
    fit = ours_fn()
    assert np.all(np.asarray(fit.fit_kind) == 2)
    ours_err = angle(np.asarray(fit.R_camera_foot).reshape(-1, 3, 3), reference)

    # --- roma (torch, batched SVD) ---
    A = torch.from_numpy(np.ascontiguousarray(a_flat))
    B = torch.from_numpy(np.ascontiguousarray(b_flat))
    with torch.no_grad():
        roma_fn = lambda: roma.rigid_points_registration(A, B)
        roma_s = timed(roma_fn, args.repeats)
        roma_R, _ = roma_fn()
    roma_err = angle(roma_R.numpy(), reference)

    # --- numpy SVD loop ---
    n_np = min(args.numpy_fits, len(a_flat))

    def numpy_loop():
        out = np.empty((n_np, 3, 3), np.float32)
        for i in range(n_np):
            ac = a_flat[i] - a_flat[i].mean(0)
            bc = b_flat[i] - b_flat[i].mean(0)
            U, _, Vt = np.linalg.svd(ac.T @ bc)
            d = np.sign(np.linalg.det(Vt.T @ U.T))
            out[i] = Vt.T @ np.diag([1.0, 1.0, d]) @ U.T
        return out

    numpy_s = timed(numpy_loop, max(1, args.repeats // 3))
    numpy_err = angle(numpy_loop(), reference[:n_np])

    truth = R_true.reshape(-1, 3, 3)
    ours_truth = float(np.median(angle(np.asarray(fit.R_camera_foot).reshape(-1, 3, 3), truth)))
    roma_truth = float(np.median(angle(roma_R.numpy(), truth)))
    fits = len(a_flat)
    figures = {
        "fits_per_s": fits / ours_s,
        "roma_fits_per_s": fits / roma_s,
        "numpy_fits_per_s": n_np / numpy_s,
        "rot_err_rad": float(np.median(ours_err)),
        "roma_rot_err_rad": float(np.median(roma_err)),
    }
    print(f"device: {jax.devices()[0].device_kind}, torch threads: {torch.get_num_threads()}")
    print(
        f"ours   fit_feet (jit, float32): {figures['fits_per_s']:>12,.0f} fits/s  median rot err vs f64 {figures['rot_err_rad']:.2e} rad"
    )
    print(
        f"roma   rigid_points_registration: {figures['roma_fits_per_s']:>10,.0f} fits/s  median rot err vs f64 {figures['roma_rot_err_rad']:.2e} rad"
    )
    print(
        f"numpy  SVD loop ({n_np} fits):    {figures['numpy_fits_per_s']:>10,.0f} fits/s  median rot err vs f64 {np.median(numpy_err):.2e} rad"
    )
    print(
        f"error against the true rotation (2 mm marker noise): ours {ours_truth:.5f} rad, roma {roma_truth:.5f} rad"
    )
    print(f"ratio ours / roma:  {figures['fits_per_s'] / figures['roma_fits_per_s']:.2f}x  (target >= 5x)")
    print(f"ratio ours / numpy: {figures['fits_per_s'] / figures['numpy_fits_per_s']:.1f}x")
    print(json.dumps(figures))


if __name__ == "__main__":
    main()
