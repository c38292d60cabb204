"""Plots of a hyperparameter search (matplotlib, Agg backend), as the thesis's Figs. 4.6-4.7, 4.12, 7.6-7.9."""

from __future__ import annotations

import numpy as np

from . import png_bytes, pyplot


def search_png(result, chosen: int, singular_values: np.ndarray, allow_unstable: bool = False) -> bytes:
    """Three panels over the selection scope's rows: best mean NMAE against delays (the Pareto
    elbow), best mean NMAE against training length (double descent, sec. 4.6.8), and the selected
    model's singular values with its truncation rank."""
    plt = pyplot()

    c = result.columns
    rows = result.rows(result.scope)
    ok = np.isfinite(c["nmae_mean"][rows]) & (c["stable"][rows] | allow_unstable)
    rows = rows[ok]
    err, q, n = c["nmae_mean"][rows], c["delays"][rows], c["train_seconds"][rows]
    fig, axes = plt.subplots(1, 3, figsize=(15, 4.2))
    for seconds in np.unique(n):
        m = n == seconds
        qs = np.unique(q[m])
        axes[0].plot(qs, [err[m & (q == v)].min() for v in qs], marker=".", label=f"{seconds:g} s")
    axes[0].axvline(c["delays"][chosen], color="k", ls="--", lw=0.8)
    axes[0].set(xlabel="delays q", ylabel="best mean NMAE over ranks", yscale="log",
                title=f"{result.spec.method}: error against delays")
    axes[0].legend(title="training", fontsize=8)
    ts = np.unique(n)
    axes[1].plot(ts, [err[n == t].min() for t in ts], marker="o")
    axes[1].axvline(c["train_seconds"][chosen], color="k", ls="--", lw=0.8)
    axes[1].set(xlabel="training length [s]", ylabel="best mean NMAE", yscale="log",
                title="error against training length")
    s = np.asarray(singular_values)
    p = int(c["rank"][chosen])
    k = np.arange(1, len(s) + 1)
    axes[2].semilogy(k[:p], s[:p], "o", label=f"kept (p = {p})")
    axes[2].semilogy(k[p:], s[p:], "x", color="gray", label="truncated")
    axes[2].set(xlabel="index", ylabel="singular value",
                title=f"q = {int(c['delays'][chosen])}, {c['train_seconds'][chosen]:g} s training")
    axes[2].legend(fontsize=8)
    fig.tight_layout()
    return png_bytes(fig)
