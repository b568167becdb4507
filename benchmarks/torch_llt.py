"""A PyTorch reference of the Lower Limb Transformer, same architecture and size as `llt_jax.LLTConfig`.

Used only by `benchmarks/model.py` to compare training throughput and batch-1 latency. It mirrors
`llt_jax/_model.py` layer for layer (two per-foot streams with their own weights, each embedding the 9
features plus their masked frame-to-frame differences and a flag (19 inputs), pre-norm blocks, keys
masked where the foot is invisible with finfo.min, a never-visible foot's stream zeroed, concatenation,
fusion block, MLP, linear head, output scale), written the way a PyTorch user would: one module per
stream in an `nn.ModuleList`, `nn.Linear` / `nn.LayerNorm` / `nn.GELU(approximate="tanh")`.
"""

from __future__ import annotations

import math

import torch
from torch import nn

from llt_jax.model import DIFFERENCE_SCALE


class Block(nn.Module):
    def __init__(self, d: int, heads: int, ffn_factor: int):
        super().__init__()
        self.heads = heads
        self.norm1 = nn.LayerNorm(d, eps=1e-6)
        self.qkv = nn.Linear(d, 3 * d)
        self.out = nn.Linear(d, d)
        self.norm2 = nn.LayerNorm(d, eps=1e-6)
        self.ffn = nn.Sequential(
            nn.Linear(d, ffn_factor * d), nn.GELU(approximate="tanh"), nn.Linear(ffn_factor * d, d)
        )

    def forward(self, x: torch.Tensor, key_mask: torch.Tensor | None) -> torch.Tensor:
        b, n, d = x.shape
        q, k, v = self.qkv(self.norm1(x)).view(b, n, 3, self.heads, d // self.heads).permute(2, 0, 3, 1, 4)
        logits = (q @ k.transpose(-1, -2)) / math.sqrt(d // self.heads)
        if key_mask is not None:
            logits = logits.masked_fill(~key_mask[:, None, None, :], torch.finfo(logits.dtype).min)
        y = (logits.softmax(-1) @ v).transpose(1, 2).reshape(b, n, d)
        x = x + self.out(y)
        return x + self.ffn(self.norm2(x))


class FootStream(nn.Module):
    def __init__(self, window: int, d: int, layers: int, heads: int, ffn_factor: int, differences: bool):
        super().__init__()
        self.differences = differences
        self.embed = nn.Linear(19 if differences else 9, d)
        self.visible_embed = nn.Parameter(torch.zeros(d))
        self.blocks = nn.ModuleList([Block(d, heads, ffn_factor) for _ in range(layers)])
        self.norm = nn.LayerNorm(d, eps=1e-6)

    def forward(self, feats: torch.Tensor, visible: torch.Tensor, position: torch.Tensor) -> torch.Tensor:
        x = torch.where(visible[..., None], feats, torch.zeros_like(feats))
        if self.differences:  # llt_jax._model._frame_differences
            both = (visible[:, 1:] & visible[:, :-1])[..., None]
            d = torch.where(both, (x[:, 1:] - x[:, :-1]) * DIFFERENCE_SCALE, torch.zeros_like(x[:, 1:]))
            d, both = (torch.nn.functional.pad(a, (0, 0, 1, 0)) for a in (d, both.to(x.dtype)))
            x = torch.cat([x, d, both], -1)
        x = self.embed(x) + visible[..., None].float() * self.visible_embed + position
        for block in self.blocks:
            x = block(x, visible)
        x = self.norm(x)
        return torch.where(visible.any(-1)[:, None, None], x, torch.zeros_like(x))


class TorchLLT(nn.Module):
    def __init__(
        self,
        window=50,
        d_foot=64,
        foot_layers=2,
        fusion_layers=1,
        heads=4,
        ffn_factor=2,
        mlp_hidden=128,
        frame_differences=True,
        label_scale=(1.0, 1.0, 0.05),
    ):
        super().__init__()
        self.position = nn.Parameter(torch.randn(window, d_foot) * 0.02)  # shared by both streams, as in JAX
        self.streams = nn.ModuleList(
            [FootStream(window, d_foot, foot_layers, heads, ffn_factor, frame_differences) for _ in range(2)]
        )
        self.fusion = nn.ModuleList([Block(2 * d_foot, heads, ffn_factor) for _ in range(fusion_layers)])
        self.norm = nn.LayerNorm(2 * d_foot, eps=1e-6)
        self.mlp = nn.Linear(2 * d_foot, mlp_hidden)
        self.act = nn.GELU(approximate="tanh")
        self.head = nn.Linear(mlp_hidden, 3)
        self.register_buffer("scale", torch.tensor(label_scale))

    def forward(self, feats: torch.Tensor, visible: torch.Tensor) -> torch.Tensor:
        """feats (B, N, 2, 9), visible (B, N, 2) bool -> (B, N, 3)."""
        z = torch.cat(
            [s(feats[:, :, i], visible[:, :, i], self.position) for i, s in enumerate(self.streams)], -1
        )
        for block in self.fusion:
            z = block(z, None)
        return self.head(self.act(self.mlp(self.norm(z)))) * self.scale


def count_params(model: nn.Module) -> int:
    return sum(p.numel() for p in model.parameters())
