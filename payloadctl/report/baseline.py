"""The report's baseline: an ARX model fitted by least squares on the identified model's own
split, scored from the same rollout starts, so the page shows whether the model is worth it."""

from __future__ import annotations

from ..linear import LinearModel
from ..models.disturbance import OnlineOffset, with_online_offset
from ..models.fitting import identify
from ..models.prediction import Prediction, score

#: output lags of the ARX baseline y_{k+1} = sum_{i<na} A_i y_{k-i} + B u_k: two per output
#: cover the velocity and the pendulum's angle and rate (a fixed order, never tuned on a flight)
ARX_LAGS = 2


def arx_baseline(model: LinearModel, flight, starts_s: list[float], horizon_s: float,
                 lags: int = ARX_LAGS) -> tuple[LinearModel, Prediction]:
    """(ARX model, its prediction): least squares y_{k+1} = sum_i A_i y_{k-i} + B (u_k - u_bar)
    on `model`'s training window (DMDc with `lags` delays at full rank p = ny q + nu, eq. 4.10
    without truncation), rolled out from `starts_s` [s] for `horizon_s` [s] and scored by NMAE
    (eq. 4.20) with `model`'s normalisation; where `model` records an online input-disturbance
    estimate (models.disturbance), the baseline gets the same one, so the two scores compare alike."""
    w = model.windows
    arx = identify(flight, "dmdc", lags, len(model.outputs) * lags + len(model.inputs), outputs=model.outputs,
                   inputs=model.inputs, protocol=w["protocol"], test_seconds=float(w["test_seconds"]),
                   train_samples=int(w["train"]["samples"]))
    estimate = model.options.get("online_offset")
    if estimate is not None:
        estimate = OnlineOffset.from_dict(estimate)
        arx = with_online_offset(arx, flight, estimate.past_seconds, estimate.gain)
    return arx, score(arx, flight, w["protocol"], len(starts_s), horizon_s, list(starts_s))
