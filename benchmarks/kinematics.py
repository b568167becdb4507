"""Leg-chain speed: batched FK and IK against pytorch-kinematics on the same chain, and one frame's latency.

    .venv/bin/python benchmarks/kinematics.py [--repeats 7] [--batch 1000]

- FK: configurations per second for the whole two-leg template (13 links), ours (jit) against
  pytorch-kinematics' `forward_kinematics_tensor` on the chain loaded from the shipped URDF.
- IK: six-joint foot poses solved per second. pytorch-kinematics' `PseudoInverseIK` on the left leg
  (pelvis -> left_foot, 6 joints) with its defaults (lr 1, up to 50 iterations, LM damping) and one
  start per pose with early stopping (the fastest setting that converges ~99.5 % of poses to its 1 mm /
  0.01 rad tolerance; 10 random restarts take ~4x longer), torch on one thread (two threads on this
  shared 2-core machine ran 20x slower), against `kinematics.solve_ik` cold-started (analytic guess + 8 LM steps) on the same
  number of leg poses (both legs of frames, so N poses = N / 2 frames). Targets: FK of uniform random
  angles inside the joint limits. Accuracy: position error per pose (pk: its best retry).
- Latency: one frame (both legs), batch 1, jitted, warm-started from the previous frame, along a smooth
  walking-like sequence.

Figures are medians over `--repeats` runs. The last line is one JSON object of those figures.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

# This file is named kinematics.py (after the package it measures): keep its folder off the path so that
# `import kinematics` finds the package, not this script.
sys.path = [p for p in sys.path if os.path.abspath(p or ".") != os.path.dirname(os.path.abspath(__file__))]

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
import pytorch_kinematics as pk  # noqa: E402
import torch  # noqa: E402

import kinematics as kin  # noqa: E402


def median_time(fn, repeats: int) -> float:
    fn()  # warm up (compile)
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return float(np.median(times))


def main() -> int:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--repeats", type=int, default=7)
    parser.add_argument("--batch", type=int, default=1000, help="IK leg poses per batch (pk problems)")
    parser.add_argument("--fk-batch", type=int, default=4096)
    parser.add_argument("--latency-frames", type=int, default=2000)
    args = parser.parse_args()
    torch.set_num_threads(1)
    print(f"jax {jax.__version__} ({jax.default_backend()}), torch {torch.__version__}, pytorch-kinematics")

    urdf = kin.template_urdf_path().read_text()
    sk = kin.skeleton_from_urdf(kin.template_urdf_path())
    chain = pk.build_chain_from_urdf(urdf)

    # ---------------------------------------------------------------- FK
    q = kin.sample_angles(sk, jax.random.key(0), (args.fk_batch,))
    q_torch = torch.tensor(np.asarray(q))
    fk = jax.jit(kin.forward_kinematics)
    t_ours = median_time(lambda: fk(sk, q).block_until_ready(), args.repeats)
    with torch.no_grad():
        t_pk = median_time(lambda: chain.forward_kinematics_tensor(q_torch), args.repeats)
    fk_per_s, pk_fk_per_s = args.fk_batch / t_ours, args.fk_batch / t_pk
    with torch.no_grad():
        pk_all = chain.forward_kinematics(q_torch[:256])
    err = max(
        np.abs(np.asarray(fk(sk, q[:256]))[:, i] - pk_all[name].get_matrix().numpy()).max()
        for i, name in enumerate(sk.link_names)
    )
    print(
        f"FK  batch {args.fk_batch}: ours {fk_per_s:,.0f}/s, pytorch-kinematics {pk_fk_per_s:,.0f}/s, "
        f"ratio {fk_per_s / pk_fk_per_s:.1f}x (max |dT| {err:.1e})"
    )

    # ---------------------------------------------------------------- IK throughput
    n_frames = args.batch // 2
    q_true = kin.sample_angles(sk, jax.random.key(1), (n_frames,))
    targets = kin.foot_poses(sk, q_true)
    solve = jax.jit(lambda T: kin.solve_ik(sk, T))
    t_ours = median_time(lambda: solve(targets).block_until_ready(), args.repeats)
    q_sol = solve(targets)
    dp, dr = kin.pose_error(sk, q_sol, targets)
    dp_mm = np.asarray(dp).reshape(-1) * 1000
    ik_per_s = 2 * n_frames / t_ours
    ik_err_mm_p99 = float(np.percentile(dp_mm, 99))
    print(
        f"IK ours: {2 * n_frames} leg poses in {t_ours * 1000:.1f} ms = {ik_per_s:,.0f}/s; position error "
        f"p50 {np.median(dp_mm):.2e} mm, p99 {ik_err_mm_p99:.2e} mm, max {dp_mm.max():.2e} mm; "
        f"orientation p99 {np.degrees(np.percentile(np.asarray(dr), 99)):.2e} deg"
    )

    leg = pk.SerialChain(chain, "left_foot", "pelvis")
    left = np.asarray(sk.legs[0])
    lim = torch.tensor(np.stack([np.asarray(sk.lower)[left], np.asarray(sk.upper)[left]], 1))
    T_left = torch.tensor(np.asarray(targets[:, 0]).repeat(2, axis=0)[: args.batch])
    goal = pk.Transform3d(matrix=T_left)

    def pk_solve():
        ik = pk.PseudoInverseIK(
            leg,
            num_retries=1,
            joint_limits=lim,
            early_stopping_any_converged=True,
            early_stopping_no_improvement="all",
        )
        return ik.solve(goal)

    torch.manual_seed(0)
    t_pk = median_time(pk_solve, args.repeats)
    sol = pk_solve()
    best = torch.argmin(sol.err_pos + sol.err_rot, dim=1)
    pk_err_mm = sol.err_pos[torch.arange(len(best)), best].numpy() * 1000
    pk_conv = float(sol.converged_any.float().mean())
    pk_per_s = args.batch / t_pk
    print(
        f"IK pytorch-kinematics PseudoInverseIK: {args.batch} poses in {t_pk * 1000:.1f} ms = {pk_per_s:,.0f}/s, "
        f"{pk_conv * 100:.1f} % converged (1 mm, 0.01 rad); error p50 {np.median(pk_err_mm):.2e} mm, "
        f"p99 {np.percentile(pk_err_mm, 99):.2e} mm"
    )
    print(f"IK ratio: {ik_per_s / pk_per_s:.1f}x (target >= 10x at <= 1 mm)")

    # ---------------------------------------------------------------- latency, one frame warm-started
    t = np.arange(args.latency_frames, dtype=np.float32) / 30.0
    qs = np.zeros((args.latency_frames, sk.n_joints), np.float32)
    for side, legj in enumerate(sk.legs):
        phase = 2 * np.pi * t + np.pi * side
        qs[:, legj[2]] = 0.1 + 0.35 * np.sin(phase)
        qs[:, legj[3]] = 0.6 + 0.5 * np.sin(phase + 1.0)
        qs[:, legj[4]] = -0.1 + 0.2 * np.sin(phase + 2.0)
    seq = kin.foot_poses(sk, jnp.asarray(qs))
    frames = [seq[i : i + 1] for i in range(args.latency_frames)]
    step = jax.jit(lambda T, q: kin.solve_ik(sk, T, q))
    prev = step(frames[0], jnp.zeros((1, sk.n_joints), jnp.float32)).block_until_ready()
    latencies = []
    for _ in range(max(1, args.repeats // 3)):
        for f in frames:
            t0 = time.perf_counter()
            prev = step(f, prev).block_until_ready()
            latencies.append(time.perf_counter() - t0)
    latency_ms = float(np.median(latencies) * 1000)
    dp, _ = kin.pose_error(sk, prev, frames[-1])
    print(
        f"latency, one frame (both legs), batch 1, warm-started: median {latency_ms:.3f} ms, "
        f"p90 {np.percentile(latencies, 90) * 1000:.3f} ms (target <= 0.2 ms); last error {float(dp.max()) * 1000:.1e} mm"
    )

    result = {
        "fk_per_s": round(fk_per_s, 1),
        "pk_fk_per_s": round(pk_fk_per_s, 1),
        "ik_solves_per_s": round(ik_per_s, 1),
        "pk_ik_solves_per_s": round(pk_per_s, 1),
        "ik_err_mm_p99": ik_err_mm_p99,
        "ik_latency_ms": latency_ms,
    }
    print(json.dumps(result))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
