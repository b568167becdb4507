"""The learning curves of a training run: its JSON-lines log drawn as a PNG."""

from __future__ import annotations

import json
import os
import pathlib

import numpy as np

from kinematics import atomic_path


def plot_learning_curves(log_path: str | os.PathLike, png_path: str | os.PathLike) -> None:
    """Plot the JSON-lines log of `train` (losses and validation speed error over steps), atomically.

    The figure is drawn on its own Agg canvas, outside pyplot, so the caller's backend stays as it is.
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    records = {}
    for line in pathlib.Path(log_path).read_text().splitlines():
        if line.strip():
            r = json.loads(line)
            records[r["step"]] = r  # a resumed run logs some steps again; keep the last
    steps = sorted(records)
    fig = Figure(figsize=(10, 3.5))
    FigureCanvasAgg(fig)
    ax1, ax2 = fig.subplots(1, 2)
    for key in ("train_loss", "val_loss", "train_drift_loss"):
        ys = [records[s].get(key) for s in steps]
        if any(y is not None and y > 0 for y in ys):
            ax1.plot(steps, [np.nan if y is None else y for y in ys], label=key)
    ax1.set_yscale("log")
    ax1.set_xlabel("step")
    ax1.set_title("loss (normalised units)")
    ax1.legend()
    for key, label in (
        ("val_speed_mae_mps", "speed MAE (m/s)"),
        ("val_angular_mae_radps", "angular MAE (rad/s)"),
    ):
        ys = [records[s].get(key, np.nan) for s in steps]
        ax2.plot(steps, ys, label=label)
    ax2.axhline(0.0288, color="grey", ls="--", lw=0.8, label="paper speed MAE")
    ax2.set_xlabel("step")
    ax2.set_title("validation")
    ax2.legend()
    fig.tight_layout()
    png_path = pathlib.Path(png_path)
    with atomic_path(png_path) as tmp:
        fig.savefig(tmp, dpi=100)
