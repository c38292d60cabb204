"""The ensemble: several delay models of one method averaged into one linear model (their mean
one-step prediction)."""

from __future__ import annotations

import numpy as np

from ..errors import SettingError
from ..linear import Identification, LinearModel, delay_model, from_output_rows
from .methods import method_of


def average_rows(rows: list[np.ndarray]) -> np.ndarray:
    """Average delay models sharing u_bar, given by their output rows G_i = [B_i, A_i, A_d,i]
    (ny, nu + ny q_i): the rows padded with zeros to the largest q, then averaged (one linear model
    whose prediction is the members' mean one-step prediction)."""
    mean = np.zeros((rows[0].shape[0], max(r.shape[1] for r in rows)))
    for r in rows:
        mean[:, :r.shape[1]] += r / len(rows)
    return mean


def average_models(models: list[LinearModel]) -> LinearModel:
    """One delay model from several of one method, outputs, inputs and u_bar (average_rows): a single
    linear model that predict and export-mpc use as any other. Windows and provenance of the member
    with the longest training window; `options.ensemble` lists the members."""
    ny, nu = models[0].n_outputs, len(models[0].inputs)
    if any(not np.array_equal(m.u_bar, models[0].u_bar) for m in models):
        raise SettingError("only models with the same input offset u_bar can be averaged")
    output_rows = average_rows([m.output_rows for m in models])
    u_bar = models[0].u_bar
    q = (output_rows.shape[1] - nu) // ny
    a, b = from_output_rows(output_rows, nu)
    longest = max(models, key=lambda m: (m.windows["train"]["samples"], m.delays))
    members = [{"delays": m.delays, "rank": m.rank, "train_samples": m.windows["train"]["samples"]} for m in models]
    identification = Identification(longest.method, max(m.rank for m in models), np.zeros(0), longest.windows,
                                    method_of(longest.method).matrices(a, b, ny, q), {**longest.options, "ensemble": members})
    return delay_model(a, b, longest.outputs, longest.inputs, longest.ts, u_bar, q, longest.provenance, identification)
