"""Training throughput and batch-1 latency of the Lower Limb Transformer, JAX against PyTorch.

Both models have the default `llt_jax.LLTConfig` architecture and the same parameter count
(`benchmarks/torch_llt.py`). Training: one Adam step (forward, loss `L_v + L_theta`, backward, update) on
a batch of random feature windows with ~70 % visible frames, features given (the rigid fit is not timed).
Latency: one window (batch 1) through the jitted pure `apply_fn` / the eager PyTorch module under
`torch.inference_mode()`. Each figure is the median of several runs, measured in this one process.
Targets: >= 2x the PyTorch training throughput, <= 0.5 ms batch-1 latency.

    .venv/bin/python benchmarks/model.py [--batch 64] [--runs 5]

Ends with one JSON line: train_samples_per_s, torch_train_samples_per_s, latency_ms, torch_latency_ms,
latency_last_frame_ms (the streaming tracker's call: the last frame's estimate only), params.
"""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import sys
import time

# benchmarks/kinematics.py would shadow the kinematics package: import the project with this folder off
# the path, then put it back (at the end) for torch_llt.
_HERE = os.path.dirname(os.path.abspath(__file__))
sys.path = [p for p in sys.path if os.path.abspath(p or ".") != _HERE]

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
import optax  # noqa: E402
import torch  # noqa: E402

import kinematics  # noqa: E402, F401
from llt_jax import LLTConfig, init_model  # noqa: E402
from llt_jax.model import count_params as jax_count_params  # noqa: E402
from training.learn.losses import llt_loss  # noqa: E402

sys.path.append(str(pathlib.Path(_HERE)))
from torch_llt import TorchLLT, count_params  # noqa: E402, I001


def _median_rate(fn, steps: int, runs: int) -> list[float]:
    rates = []
    for _ in range(runs):
        t = time.perf_counter()
        fn(steps)
        rates.append(steps / (time.perf_counter() - t))
    return rates


def _latency_ms(call, n: int, runs: int) -> list[float]:
    out = []
    for _ in range(runs):
        ts = []
        for _ in range(n):
            t = time.perf_counter()
            call()
            ts.append(time.perf_counter() - t)
        out.append(1e3 * float(np.median(ts)))
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--batch", type=int, default=64)
    parser.add_argument("--steps", type=int, default=20, help="train steps per run")
    parser.add_argument("--runs", type=int, default=5)
    parser.add_argument("--latency-calls", type=int, default=200)
    args = parser.parse_args()

    config = LLTConfig()
    rng = np.random.default_rng(0)
    feats = rng.normal(size=(args.batch, config.window, 2, 9)).astype(np.float32)
    vis = rng.uniform(size=(args.batch, config.window, 2)) < 0.7
    labels = rng.normal(size=(args.batch, config.window, 3)).astype(np.float32) * np.float32(0.5)
    valid = np.ones((args.batch, config.window), bool)
    dt = np.full((args.batch, config.window), 0.04, np.float32)

    # --- JAX ---
    apply_fn, params = init_model(config, jax.random.key(0))
    # Latency first, on a freshly compiled program (as a streaming caller sees it).
    infer = jax.jit(apply_fn)
    x1, v1 = jnp.asarray(feats[:1]), jnp.asarray(vis[:1])
    infer(params, x1, v1).block_until_ready()
    jax_lat = _latency_ms(lambda: infer(params, x1, v1).block_until_ready(), args.latency_calls, args.runs)
    # What the streaming tracker calls: only the last frame's estimate (the fusion block's last query).
    infer_last = jax.jit(lambda p, x, v: apply_fn(p, x, v, last_only=True))
    infer_last(params, x1, v1).block_until_ready()
    last_lat = _latency_ms(
        lambda: infer_last(params, x1, v1).block_until_ready(), args.latency_calls, args.runs
    )
    tx = optax.adam(1e-3)
    opt_state = tx.init(params)

    @jax.jit
    def step(params, opt_state, feats, vis, labels, valid, dt):
        def loss_fn(p):
            return llt_loss(apply_fn(p, feats, vis), labels, valid, dt, config.label_scale).total

        loss, grads = jax.value_and_grad(loss_fn)(params)
        updates, opt_state = tx.update(grads, opt_state, params)
        return optax.apply_updates(params, updates), opt_state, loss

    batch = [jnp.asarray(a) for a in (feats, vis, labels, valid, dt)]
    state = step(params, opt_state, *batch)
    jax.block_until_ready(state)

    def jax_train(n):
        nonlocal state
        for _ in range(n):
            state = step(state[0], state[1], *batch)
        jax.block_until_ready(state)

    jax_rates = [r * args.batch for r in _median_rate(jax_train, args.steps, args.runs)]

    # --- PyTorch ---
    torch.manual_seed(0)
    model = TorchLLT(
        config.window,
        config.d_foot,
        config.foot_layers,
        config.fusion_layers,
        config.heads,
        config.ffn_factor,
        config.mlp_hidden,
        config.frame_differences,
        config.label_scale,
    )
    opt = torch.optim.Adam(model.parameters(), 1e-3)
    tb = [torch.from_numpy(a) for a in (feats, vis, labels, valid)]
    scale = torch.tensor(config.label_scale)

    def torch_step():
        pred = model(tb[0], tb[1])
        err = (pred - tb[2]) / scale
        loss = err[..., :2].square().mean(-1)[tb[3]].mean() + err[..., 2].square()[tb[3]].mean()
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()

    torch_step()

    def torch_train(n):
        for _ in range(n):
            torch_step()

    torch_rates = [r * args.batch for r in _median_rate(torch_train, args.steps, args.runs)]
    t1, tv1 = tb[0][:1], tb[1][:1]
    with torch.inference_mode():
        model(t1, tv1)
        torch_lat = _latency_ms(lambda: model(t1, tv1), args.latency_calls, args.runs)

    n_jax, n_torch = jax_count_params(params), count_params(model)
    assert n_jax == n_torch, (n_jax, n_torch)
    res = {
        "train_samples_per_s": float(np.median(jax_rates)),
        "torch_train_samples_per_s": float(np.median(torch_rates)),
        "latency_ms": float(np.median(jax_lat)),
        "torch_latency_ms": float(np.median(torch_lat)),
        "latency_last_frame_ms": float(np.median(last_lat)),
        "params": n_jax,
    }
    print(
        f"devices: {jax.devices()}, torch threads: {torch.get_num_threads()}, batch {args.batch}, params {n_jax}"
    )
    print(f"JAX   train samples/s per run: {[round(r) for r in jax_rates]}")
    print(f"torch train samples/s per run: {[round(r) for r in torch_rates]}")
    print(f"JAX   batch-1 latency ms per run: {[round(r, 3) for r in jax_lat]}")
    print(f"torch batch-1 latency ms per run: {[round(r, 3) for r in torch_lat]}")
    print(f"JAX   batch-1 last-frame-only latency ms per run: {[round(r, 3) for r in last_lat]}")
    print(
        f"training: JAX / torch = {res['train_samples_per_s'] / res['torch_train_samples_per_s']:.2f}x (target >= 2x); "
        f"latency: JAX {res['latency_ms']:.3f} ms (target <= 0.5 ms), torch / JAX = "
        f"{res['torch_latency_ms'] / res['latency_ms']:.2f}x"
    )
    print(json.dumps(res))


if __name__ == "__main__":
    main()
