"""The input disturbance estimated online before each rollout (models.disturbance, issue 24)."""

import json

import numpy as np
import pytest

from payloadctl.canonical import checksum
from payloadctl.errors import DataError
from payloadctl.linear import output_rows
from payloadctl.models.disturbance import OnlineOffset, online_offsets, with_online_offset
from payloadctl.models.rollout import rollout

TS = 0.1
A_TOP = np.array([[0.95, 0.02, 0.0, 0.0], [-0.05, 0.97, 0.0, -0.02]])  # y_{k+1} from [y_k; y_{k-1}]
B_TOP = np.array([[0.1], [0.04]])


def delay_system():
    """(A, B) of the two-delay model with output rows [B_TOP, A_TOP]."""
    a = np.zeros((4, 4))
    a[:2], a[2:, :2] = A_TOP, np.eye(2)
    return a, np.vstack([B_TOP, np.zeros((2, 1))])


def test_the_offset_a_biased_input_record_asks_for_is_recovered_before_each_start():
    """A record whose logged input is the plant's plus 0.4 (a constant input disturbance): at each start
    with at least P seconds before it the estimate is 0.4 exactly (gain 1) or kappa 0.4; none before."""
    a, b = delay_system()
    rng = np.random.default_rng(5)
    plant_u = rng.standard_normal((1, 399, 1))
    y = np.concatenate([[[0.0, 0.0]], rollout(a, b, np.zeros((1, 4)), plant_u, 2)[0]])  # y_0 = y_1 = 0 history
    u = np.concatenate([plant_u[0], [[0.0]]]) + 0.4  # what the log holds: u_k for k = 0 .. 399
    G = output_rows(a, b, 2)
    starts = np.array([5, 30, 120, 300])
    full = OnlineOffset(2.0, 1.0, np.ones(2))  # 20-sample past rollouts
    d = online_offsets(G, y[1:], u, starts, full, TS)
    assert d[0, 0] == 0.0  # 5 samples of past: too few for one 20-sample rollout
    np.testing.assert_allclose(d[1:, 0], 0.4, atol=1e-9)
    half = online_offsets(G, y[1:], u, starts, OnlineOffset(2.0, 0.5, np.ones(2)), TS)
    np.testing.assert_allclose(half[1:, 0], 0.2, atol=1e-9)
    # causal: what comes after a start changes nothing in its estimate
    later = u.copy()
    later[121:] += 3.0
    np.testing.assert_allclose(online_offsets(G, y[1:], later, starts[:3], full, TS), d[:3], atol=1e-12)


def test_score_applies_the_estimate_a_model_records_on_a_biased_simulated_flight(tmp_path):
    """A simulated flight whose test window's logged an_sp carries +0.3 m/s^2 the plant never got: the
    model recording the estimate (gain 1) finds about 0.3 before every start with past and predicts
    far better; without it (online_offset=False, or gain 0) the score is the plain model's. The
    estimate survives the model file."""
    from payloadctl.models.fitting import identify, table_arrays
    from payloadctl.models.prediction import score
    from payloadctl.sim import SimParams, random_step_schedule, simulate
    from payloadctl.smoothing import smooth_flight
    from payloadctl.store.model import model_bytes, read_model, write_model
    from payloadctl.table import Flight

    result = simulate(SimParams(payload="single", length=1.0, mass=0.2, wind_mean=0.5),
                      random_step_schedule(100, seed=7), duration=100.0, seed=7)
    flight = smooth_flight(result.to_flight(ts=0.03), "loess", 20, "gaussian", 8)
    model = identify(flight, "dmdc", 10, 12)
    data = flight.data.copy()
    data.loc[data["time"] - data["time"].iloc[0] < 50.0, "an_sp"] += 0.3
    biased = Flight(data, flight.meta)
    estimating = with_online_offset(model, flight, 2.0, 1.0)
    write_model(tmp_path / "m.json", estimating)
    stored = read_model(tmp_path / "m.json")
    assert stored.options["online_offset"] == estimating.options["online_offset"]
    plain = score(model, biased, n_rollouts=10, horizon_seconds=20.0)
    online = score(stored, biased, n_rollouts=10, horizon_seconds=20.0)
    y, u = table_arrays(biased, model.outputs, model.inputs)
    d = online_offsets(model.output_rows, y, u - model.u_bar, online.starts,
                       OnlineOffset.from_dict(stored.options["online_offset"]), model.ts)
    assert d[0, 0] == 0.0 and np.all(np.abs(d[1:, 0] - 0.3) < 0.05)
    assert online.nmae_mean < 0.4 * plain.nmae_mean
    assert score(stored, biased, n_rollouts=10, horizon_seconds=20.0, online_offset=False).nmae_mean == plain.nmae_mean
    assert "online_offset" not in with_online_offset(estimating, flight, 2.0, 0.0).options
    # a garbled estimate is refused on load
    doc = json.loads(model_bytes(estimating))
    doc["options"]["online_offset"]["gain"] = 1.5
    doc["checksum"]["value"] = checksum(doc)
    (tmp_path / "bad.json").write_text(json.dumps(doc))
    with pytest.raises(DataError, match="online_offset"):
        read_model(tmp_path / "bad.json")
