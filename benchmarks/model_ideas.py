"""Ideas for the LLT's batch-1 latency (issue 17), each measured against the shipped code in one process.

    .venv/bin/python benchmarks/model_ideas.py [--calls 2000] [--rounds 7]

The shipped model's last-frame estimate on one window, as the streaming tracker calls it
(`apply_fn(..., last_only=True)`), jitted once per variant:

- `current`: the code as it is;
- `all_queries`: every frame's fusion query and head, then the last row (what `last_only` saves);
- `q_last_only`: the fusion block's query projection for the last frame only (the keys and values for
  every frame), instead of one projection for all frames and then the last query;
- `block_diagonal`: each per-foot linear map as one matmul with a block-diagonal kernel (the two feet's
  inputs side by side, twice the multiply-adds, one dot instead of two);
- `einsum`: each per-foot linear map as one batched einsum over the stream axis.

Each variant is traced with its change in place, then all are timed in interleaved rounds (medians of
the rounds' medians), and checked against `current` (same outputs to 1e-5). XLA flags cannot change
inside a process: run the script again with `XLA_FLAGS=...` to measure one. The last line is one JSON
object: `<variant>_ms`, and `<variant>_max_abs_diff`.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

sys.path = [p for p in sys.path if os.path.abspath(p or ".") != os.path.dirname(os.path.abspath(__file__))]

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

import llt_jax as L  # noqa: E402
from llt_jax import _model  # noqa: E402


def _block_diagonal(self, x, columns=None):
    kernel, bias = self.kernel[...], self.bias[...]
    if columns is not None:
        kernel, bias = kernel[..., columns], bias[..., columns]
    s, d_in, d_out = kernel.shape
    if s == 1:
        return x @ kernel[0] + _model._lift(bias, x.ndim)
    eye = jnp.eye(s, dtype=kernel.dtype)
    big = jnp.einsum("st,sio->sito", eye, kernel).reshape(s * d_in, s * d_out)
    y = x.reshape(*x.shape[:-2], s * d_in) @ big
    return y.reshape(*x.shape[:-2], s, d_out) + _model._lift(bias, x.ndim)


def _q_last_only(self, x, key_mask, last_only=False):
    if not last_only:
        return _block(self, x, key_mask)
    *lead, n, s, d = x.shape
    h, dh = self.norm1(x), d // self.heads
    kernel, bias = self.qkv.kernel[...], self.qkv.bias[...]
    kv = (jnp.einsum("...si,sio->...so", h, kernel[..., d:]) + bias[..., d:]).reshape(
        *lead, n, s, 2, self.heads, dh
    )
    q = (jnp.einsum("...si,sio->...so", h[..., -1:, :, :], kernel[..., :d]) + bias[..., :d]).reshape(
        *lead, 1, s, self.heads, dh
    )
    q, k, v = (jnp.moveaxis(a, -4, -3) for a in (q, kv[..., 0, :, :], kv[..., 1, :, :]))
    y = _model._masked_attention(q, k, v, None if key_mask is None else jnp.moveaxis(key_mask, -1, -2))
    x = x[..., -1:, :, :] + self.out(jnp.moveaxis(y, -3, -4).reshape(*lead, 1, s, d))
    return x + self.ffn_out(jax.nn.gelu(self.ffn_in(self.norm2(x))))


_block = _model.Block.__call__


def _einsum(self, x, columns=None):
    kernel, bias = self.kernel[...], self.bias[...]
    if columns is not None:
        kernel, bias = kernel[..., columns], bias[..., columns]
    return jnp.einsum("...si,sio->...so", x, kernel) + _model._lift(bias, x.ndim)


def main() -> int:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--calls", type=int, default=2000)
    parser.add_argument("--rounds", type=int, default=7)
    args = parser.parse_args()

    apply_fn, params, config = L.load_model()
    rng = np.random.default_rng(0)
    x = jnp.asarray(rng.normal(size=(1, config.window, 2, 9)), jnp.float32)
    v = jnp.asarray(rng.uniform(size=(1, config.window, 2)) < 0.8)
    extra = {"frame_interval": jnp.ones(1)} if config.rate_input else {}
    linear, block = _model.StackedLinear.__call__, _model.Block.__call__
    variants = {  # (StackedLinear.__call__, Block.__call__, last_only)
        "current": (linear, block, True),
        "all_queries": (linear, block, False),
        "q_last_only": (linear, _q_last_only, True),
        "block_diagonal": (_block_diagonal, block, True),
        "einsum": (_einsum, block, True),
    }
    compiled, outputs = {}, {}
    for name, (call, block_call, last_only) in variants.items():
        _model.StackedLinear.__call__, _model.Block.__call__ = call, block_call
        try:
            fn = jax.jit(lambda p, a, b, lo=last_only: apply_fn(p, a, b, last_only=lo, **extra)[:, -1])
            outputs[name] = np.asarray(fn(params, x, v))  # traced and compiled with the change in place
        finally:
            _model.StackedLinear.__call__, _model.Block.__call__ = linear, block
        compiled[name] = fn
    rounds: dict[str, list[float]] = {k: [] for k in variants}
    for r in range(args.rounds):
        for name, fn in compiled.items():
            ms = np.empty(args.calls)
            for i in range(args.calls):
                a = time.perf_counter()
                fn(params, x, v).block_until_ready()
                ms[i] = 1e3 * (time.perf_counter() - a)
            rounds[name].append(float(np.median(ms)))
        print(f"round {r + 1}: " + ", ".join(f"{k} {t[-1]:.3f} ms" for k, t in rounds.items()), flush=True)
    figures = {}
    for name in variants:
        figures[f"{name}_ms"] = float(np.median(rounds[name]))
        figures[f"{name}_max_abs_diff"] = float(np.abs(outputs[name] - outputs["current"]).max())
        if figures[f"{name}_max_abs_diff"] > 1e-5:  # a variant that computes something else is no idea
            raise SystemExit(
                f"{name}: outputs differ from the current code by {figures[f'{name}_max_abs_diff']:.2e}"
            )
    base = figures["current_ms"]
    for name in variants:
        print(
            f"{name:15s} {figures[f'{name}_ms']:.3f} ms ({figures[f'{name}_ms'] / base:.2f}x current), "
            f"max |diff| {figures[f'{name}_max_abs_diff']:.1e}"
        )
    print(json.dumps(figures))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
