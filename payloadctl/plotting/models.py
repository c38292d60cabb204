"""Plots of model predictions (matplotlib, Agg backend): measured against predicted per output
and rollout, as the thesis's Figs. 4.18-4.19 and 7.10-7.15."""

from __future__ import annotations

import numpy as np

from ..table import UNITS
from . import png_bytes, pyplot


def prediction_png(prediction, time: np.ndarray, title: str) -> bytes:
    """One panel per output: the measured signal over the rollouts' span and each run's prediction."""
    plt = pyplot()

    ny = len(prediction.outputs)
    fig, axes = plt.subplots(ny, 1, figsize=(11, 2.6 * ny), sharex=True, squeeze=False)
    runs, horizon, _ = prediction.predicted.shape
    t0 = time[0]
    colors = plt.get_cmap("tab10")
    for j, (name, ax) in enumerate(zip(prediction.outputs, axes[:, 0])):
        scale = np.degrees(1.0) if UNITS.get(name) == "rad" else 1.0
        unit = "deg" if UNITS.get(name) == "rad" else UNITS.get(name, "")
        for r in range(runs):
            s = int(prediction.starts[r])
            t = time[s : s + horizon] - t0
            ax.plot(t, scale * prediction.measured[r, :, j], color="k", lw=1.0, label="measured" if r == 0 else None)
            ax.plot(t, scale * prediction.predicted[r, :, j], color=colors(r % 10), lw=1.0, ls="--",
                    label="predicted" if r == 0 else None)
        ax.set_ylabel(f"{name} [{unit}]")
        ax.set_title(f"{name}: NMAE {prediction.nmae[j]:.4f}", fontsize=9, loc="left")
        ax.grid(alpha=0.3)
    axes[0, 0].legend(loc="upper right", fontsize=8)
    axes[-1, 0].set_xlabel("time since the table's first sample [s]")
    fig.suptitle(f"{title}: mean NMAE {prediction.nmae_mean:.4f} over {runs} rollouts of {horizon} samples", fontsize=10)
    fig.tight_layout()
    return png_bytes(fig)
