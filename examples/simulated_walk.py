"""Make examples/simulated_walk.bvh: a simulated walk, IK on the subject's leg chain, avatar as BVH.

    .venv/bin/python examples/simulated_walk.py [--seed 7] [--seconds 8] [--out examples/simulated_walk.bvh]

The trunk trajectory is the simulator's ground truth (T_world_waist); the legs come from IK of the
simulated feet seen from the waist, frame by frame with the previous frame as warm start. Import the
file into Blender (File > Import > Motion Capture (.bvh), scale 0.01) or check it with
`tests/test_kinematics_example.py`, which reads it back through kinematics.read_bvh.
"""

from __future__ import annotations

import argparse
import pathlib

import jax
import numpy as np

import kinematics as kin
from training.sim.simulator import simulate_motion

HERE = pathlib.Path(__file__).resolve().parent


def simulated_walk(seed: int = 7, seconds: float = 8.0, fps: float = 25.0):
    """The simulated motion, the subject's skeleton and the IK joint angles (T, J)."""
    motion = simulate_motion(np.random.default_rng(seed), minutes=seconds / 60.0, fps=fps)
    skeleton = kin.skeleton_from_subject(motion.subject)
    T_waist_world = np.linalg.inv(motion.T_world_waist)
    Ts_waist_foot = np.einsum("tab,tfbc->tfac", T_waist_world, motion.T_world_foot).astype(np.float32)

    @jax.jit
    def track(Ts):
        def step(q_prev, T):
            q = kin.solve_ik(skeleton, T, q_prev)
            return q, q

        return jax.lax.scan(step, skeleton.q_neutral, Ts)[1]

    q = np.asarray(track(Ts_waist_foot))
    return motion, skeleton, q, Ts_waist_foot


def main() -> int:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--seed", type=int, default=7)
    parser.add_argument("--seconds", type=float, default=8.0)
    parser.add_argument("--out", type=pathlib.Path, default=HERE / "simulated_walk.bvh")
    parser.add_argument("--gif", type=pathlib.Path, default=None, help="also render a stick-figure GIF")
    args = parser.parse_args()
    motion, skeleton, q, Ts = simulated_walk(args.seed, args.seconds)
    dp, dr = kin.pose_error(skeleton, q, Ts)
    print(
        f"{len(q)} frames; IK foot error p99 {np.percentile(dp, 99) * 1000:.3f} mm, "
        f"max {np.max(dp) * 1000:.3f} mm, {np.degrees(np.percentile(dr, 99)):.3f} deg p99"
    )
    path = kin.export_avatar_bvh(args.out, skeleton, q, motion.T_world_waist, motion.fps)
    print(f"wrote {path}")
    if args.gif is not None:
        print(
            f"wrote {kin.render_stick_figure(args.gif, skeleton, q, motion.T_world_waist, motion.fps, stride=2)}"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
