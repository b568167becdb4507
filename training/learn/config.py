"""What decides a training run: `TrainConfig` (the optimiser, schedule, data windows, augmentation and
early stopping) and the presets of the command line (`PRESETS`, and the model each trains,
`MODEL_PRESETS`)."""

from __future__ import annotations

import dataclasses
from typing import Any

from llt_jax.model import LLTConfig
from training.data.windows import AugmentConfig


@dataclasses.dataclass(frozen=True)
class TrainConfig:
    """Everything that decides the result of a run (the time budget does not: it only stops it early)."""

    batch_size: int = 64
    learning_rate: float = 2e-3
    schedule: str = "cosine"
    """'cosine' (linear warm-up then cosine decay to 1 % over all steps) or 'constant'."""
    warmup_steps: int = 200
    epochs: int = 30
    stride: int = 5
    """Frames between the starts of consecutive training windows."""
    turn_weight: float = 1.0
    """λ of the paper's eq. 1."""
    drift_weight: float = 0.0
    """μ of the drift term (0 = off)."""
    grad_clip: float = 1.0
    eval_every: int = 200
    """Steps between validation passes (and checkpoints)."""
    patience: int = 0
    """Early stopping: stop after this many validation passes without improvement (0 = never)."""
    seed: int = 0
    augment: AugmentConfig = AugmentConfig()
    max_steps: int = 0
    """The schedule's length in steps where fewer than `epochs` take (0 = all epochs); unlike the
    command's `--max-steps`, which stops a run early, this shortens the learning-rate schedule too."""

    def __post_init__(self):
        if isinstance(self.augment, dict):
            object.__setattr__(self, "augment", AugmentConfig(**self.augment))
        if self.schedule not in ("cosine", "constant"):
            raise ValueError(f"TrainConfig: schedule must be 'cosine' or 'constant', not {self.schedule!r}")
        if self.batch_size < 1 or self.epochs < 1 or self.eval_every < 1 or self.max_steps < 0:
            raise ValueError(
                f"TrainConfig: batch_size, epochs and eval_every must be positive, max_steps 0 or positive ({self})"
            )

    def as_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


PRESETS = {
    # Chosen over the paper's settings because it trained this model better (docs/training.md): a smaller
    # lr with warm-up and cosine decay, and a larger batch.
    "default": TrainConfig(),
    # Paper §3.2.3: Adam, lr 1e-2, batch 32, up to 30 epochs with early stopping.
    "paper": TrainConfig(batch_size=32, learning_rate=1e-2, schedule="constant", warmup_steps=0, patience=5),
    # A small model in about two minutes on 2 CPU cores (docs/training.md, "--preset quick"): fewer,
    # sparser windows, a short warm-up and frequent validation.
    "quick": TrainConfig(
        batch_size=32,
        learning_rate=3e-3,
        warmup_steps=50,
        epochs=40,
        stride=10,
        eval_every=200,
        max_steps=4000,
    ),
}

MODEL_PRESETS = {
    # The model a preset trains where it differs from `LLTConfig()`; size flags override it.
    # The shipped model's (session 5: the odometry inputs won on validation, REPRODUCE.md).
    "default": LLTConfig(odometry=True),
    "quick": LLTConfig(
        d_foot=32, foot_layers=1, fusion_layers=1, heads=4, ffn_factor=2, mlp_hidden=64, odometry=True
    ),
}
