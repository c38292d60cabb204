"""Protocols (windows, starts, offsets), NMAE, model files: round trip, determinism, validation,
and models fitted to simulated payload flights tracking them."""

import json

import numpy as np
import pytest

from payloadctl.errors import DataError, SettingError
from payloadctl.models import protocol as P
from payloadctl.models.fitting import identify
from payloadctl.models.prediction import score, score_whitebox
from payloadctl.models.metrics import nmae, output_range
from payloadctl.store.model import model_bytes, read_model, write_model


def test_thesis_windows_and_starts_follow_the_protocol():
    w = P.split(4564, 0.03, "thesis", 50.0, train_samples=3333)
    assert (w.test, w.train, w.offset, w.scale) == ((0, 1667), (0, 3333), (0, 4564), (0, 4564))
    starts = P.rollout_starts(w, delays=44, horizon=P.samples_for(20.0, 0.03), n_rollouts=10)
    # 1-based s_i = q + 1 + i * floor((1667 - 666 - q) / 10)
    assert P.samples_for(20.0, 0.03) == 666
    np.testing.assert_array_equal(starts + 1, 44 + 1 + np.arange(10) * ((1667 - 666 - 44) // 10))
    assert P.samples_for(5.0, 0.03) == 166 and P.samples_for(10.0, 0.03) == 333


def test_honest_windows_never_overlap_and_skip_half_the_smoothing_window():
    history = [{"stage": "ingest", "params": {}},
               {"stage": "smooth", "params": {"state_method": "loess", "state_window": 20,
                                              "input_method": "gaussian", "input_window": 6}}]
    guard = P.smoothing_guard(history)
    assert guard == 10
    w = P.split(4564, 0.03, "honest", 50.0, train_seconds=60.0, guard=guard)
    assert w.test == (0, 1667) and w.train == (1677, 1677 + 2000)
    assert w.offset == w.train and w.scale == w.test
    starts = P.rollout_starts(w, delays=30, horizon=666, n_rollouts=10)
    assert starts[0] == 29 and starts[-1] == 1667 - 666 and np.all(np.diff(starts) > 0)
    assert P.split(4564, 0.03, "honest", 50.0, guard=guard).train == (1677, 4564)


def test_impossible_windows_are_refused():
    with pytest.raises(SettingError, match="not both"):
        P.split(4000, 0.03, "honest", train_seconds=10, train_samples=100)
    with pytest.raises(DataError, match="only 2333 follow"):
        P.split(4000, 0.03, "honest", train_seconds=100.0)
    with pytest.raises(DataError, match="too short for a 50 s test window"):
        P.split(1000, 0.03, "honest")
    with pytest.raises(SettingError, match="unknown protocol"):
        P.split(4000, 0.03, "insample")
    w = P.split(2000, 0.03, "honest")
    with pytest.raises(DataError, match="too short for 666-sample rollouts"):
        P.rollout_starts(w, delays=1200, horizon=666)


def test_nmae_is_range_normalised_mean_absolute_error_averaged_over_runs():
    measured = np.zeros((2, 4, 2))
    predicted = np.zeros((2, 4, 2))
    predicted[0, :, 0] = 1.0  # run 0, output 0: MAE 1
    predicted[1, 1, 1] = -4.0  # run 1, output 1: MAE 1
    scale = np.array([2.0, 4.0])
    np.testing.assert_allclose(nmae(predicted, measured, scale), [0.25, 0.125])
    y = np.array([[0.0, 1.0], [2.0, -1.0], [1.0, 3.0]])
    np.testing.assert_array_equal(output_range(y, (0, 3)), [2.0, 4.0])
    with pytest.raises(DataError, match="constant"):
        output_range(np.ones((5, 1)), (0, 5))


@pytest.fixture(scope="module")
def sim_flight():
    """150 s of a simulated single-pendulum flight (l = 1 m, m_p = 0.2 kg), smoothed as the thesis did."""
    from payloadctl.sim import SimParams, random_step_schedule, simulate
    from payloadctl.smoothing import smooth_flight

    result = simulate(SimParams(payload="single", length=1.0, mass=0.2), random_step_schedule(150, seed=3),
                      duration=150.0, seed=3)
    return smooth_flight(result.to_flight(ts=0.03), "loess", 20, "gaussian", 8)


def test_models_track_a_simulated_payload_flight_out_of_sample(sim_flight):
    # honest protocol: 50 s test window, 90 s of training after it; 10 rollouts of 20 s
    for method in ("dmdc", "havok"):
        model = identify(sim_flight, method, delays=40, rank=30, train_seconds=90.0)
        assert model.windows["train"]["start_sample"] == 1667 + 10
        pred = score(model, sim_flight)
        nm = dict(zip(pred.outputs, pred.nmae))
        # the swing is tracked closely; the velocity drifts under the open-loop input (offset, drag)
        assert nm["swing_n"] < 0.04, nm
        assert nm["vn"] < 0.2, nm
        assert model.eigenvalue_magnitudes[0] < 1.001
    # the pendulum on a cart with the true parameters: close on the swing too, as in Fig. 4.15
    truth = score_whitebox(sim_flight, 0.796, 0.2, 1.0)
    assert truth.nmae[1] < 0.08, truth.summary()
    # a wrong length predicts the swing far worse
    wrong = score_whitebox(sim_flight, 0.796, 0.2, 0.5)
    assert wrong.nmae[1] > 2 * truth.nmae[1]


def test_model_file_round_trips_and_is_deterministic(sim_flight, tmp_path):
    model = identify(sim_flight, "havok", delays=12, rank=10, train_seconds=60.0, outputs=["vn", "swing_n"])
    write_model(tmp_path / "a.json", model)
    again = identify(sim_flight, "havok", delays=12, rank=10, train_seconds=60.0)
    write_model(tmp_path / "b.json", again)
    assert (tmp_path / "a.json").read_bytes() == (tmp_path / "b.json").read_bytes()
    back = read_model(tmp_path / "a.json")
    for key in ("A", "B", "u_bar", "singular_values"):
        np.testing.assert_array_equal(getattr(back, key), getattr(model, key))
    np.testing.assert_array_equal(back.eigenvalue_magnitudes, model.eigenvalue_magnitudes)
    np.testing.assert_array_equal(back.matrices["A_tilde"], model.matrices["A_tilde"])
    assert back.windows == model.windows and back.options == model.options
    assert model_bytes(back) == (tmp_path / "a.json").read_bytes()
    np.testing.assert_array_equal(score(back, sim_flight).nmae, score(model, sim_flight).nmae)
    doc = json.loads((tmp_path / "a.json").read_text())
    assert doc["schema"] == "payloadctl.model" and doc["outputs"][1] == {"name": "swing_n", "unit": "rad"}
    assert len(doc["A"]) == 24 and doc["provenance"]["history"][-1]["stage"] == "smooth"


def test_model_file_carries_its_control_model(sim_flight, tmp_path):
    """Issue 21: a search's model file carries the single model export-mpc builds on (its control
    section), validated like the model; a file without one (fit-dmdc, version 2) is its own."""
    from payloadctl.canonical import checksum
    from payloadctl.store.model import read_control_model

    model = identify(sim_flight, "dmdc", delays=8, rank=6, train_seconds=60.0)
    control = identify(sim_flight, "dmdc", delays=5, rank=6, train_seconds=30.0)
    write_model(tmp_path / "m.json", model, control)
    assert read_model(tmp_path / "m.json").delays == 8
    back, section = read_control_model(tmp_path / "m.json")
    assert section and back.delays == 5
    np.testing.assert_array_equal(back.A, control.A)
    write_model(tmp_path / "single.json", model)
    assert read_control_model(tmp_path / "single.json")[1] is False
    doc = json.loads((tmp_path / "single.json").read_text())
    doc["schema_version"] = 2
    doc["checksum"]["value"] = checksum(doc)
    (tmp_path / "v2.json").write_text(json.dumps(doc))
    assert read_control_model(tmp_path / "v2.json")[0].delays == 8
    doc = json.loads((tmp_path / "m.json").read_text())
    doc["control"]["A"].pop()
    doc["checksum"]["value"] = checksum(doc)
    (tmp_path / "bad.json").write_text(json.dumps(doc))
    with pytest.raises(DataError, match="control section: model entry 'A' has shape"):
        read_control_model(tmp_path / "bad.json")


@pytest.mark.parametrize(
    "edit, message",
    [
        (lambda d: d.update(schema_version=99), "version 99 is not supported"),
        (lambda d: d.update(schema="other"), "not a payloadctl model file"),
        (lambda d: d["A"].pop(), "shape"),
        (lambda d: d.pop("u_bar"), "lacks 'u_bar'"),
        (lambda d: d.update(method="sindy"), "unknown model method"),
        (lambda d: d["windows"].pop("train"), "windows are incomplete"),
        (lambda d: d["outputs"].__setitem__(1, d["outputs"][0]), "more than once"),
    ],
)
def test_model_file_validation(sim_flight, tmp_path, edit, message):
    """Each edit with the checksum recomputed (so the check after it is what refuses)."""
    from payloadctl.canonical import checksum

    model = identify(sim_flight, "dmdc", delays=5, rank=6, train_seconds=30.0)
    doc = json.loads(model_bytes(model))
    edit(doc)
    doc["checksum"]["value"] = checksum(doc)
    (tmp_path / "m.json").write_text(json.dumps(doc))
    with pytest.raises(DataError, match=message):
        read_model(tmp_path / "m.json")


@pytest.mark.parametrize("edit", [lambda d: d["B"][0].__setitem__(0, -d["B"][0][0]), lambda d: d["outputs"].reverse()],
                         ids=["reversed B", "reversed outputs"])
def test_wrong_way_model_is_read_and_scored_but_no_controller_is_made_from_it(sim_flight, tmp_path, edit):
    """The direction check sits where a controller is made (issue 23, regression 1): read_model reads
    the model and reports it in `warnings`; predict scores it; control_model_of refuses it."""
    from payloadctl.control.export import control_model_of
    from payloadctl.canonical import checksum

    model = identify(sim_flight, "dmdc", delays=5, rank=6, train_seconds=30.0)
    assert model.warnings == []
    doc = json.loads(model_bytes(model))
    edit(doc)
    doc["checksum"]["value"] = checksum(doc)
    (tmp_path / "m.json").write_text(json.dumps(doc))
    back = read_model(tmp_path / "m.json")
    assert len(back.warnings) == 1 and "wrong way" in back.warnings[0]
    assert np.all(np.isfinite(score(back, sim_flight).nmae))
    with pytest.raises(DataError, match="wrong way"):
        control_model_of(back)
    control_model_of(model)


def test_a_model_read_model_would_refuse_is_never_written(sim_flight, tmp_path):
    """One validator at write and at load (issue 25 item 6)."""
    from dataclasses import replace

    model = identify(sim_flight, "dmdc", delays=5, rank=6, train_seconds=30.0)
    with pytest.raises(DataError, match="more than once"):
        write_model(tmp_path / "m.json", replace(model, outputs=["vn", "vn"]))
    with pytest.raises(DataError, match="non-finite"):
        write_model(tmp_path / "m.json", replace(model, A=model.A * np.nan))
    assert not (tmp_path / "m.json").exists()
    with pytest.raises(SettingError, match="more than once"):
        identify(sim_flight, "dmdc", delays=5, rank=6, outputs=["vn", "vn"])


def test_model_file_edited_without_its_checksum_is_refused(sim_flight, tmp_path):
    doc = json.loads(model_bytes(identify(sim_flight, "dmdc", delays=5, rank=6, train_seconds=30.0)))
    doc["u_bar"][0] += 0.5
    (tmp_path / "m.json").write_text(json.dumps(doc))
    with pytest.raises(DataError, match="checksum mismatch"):
        read_model(tmp_path / "m.json")


def test_black_box_follows_a_double_pendulum_where_the_white_box_cannot():
    """Thesis sec. 4.6.9 (Figs. 4.16, 4.19): l1 = 1 m, m1 = 0.2 kg, l2 = 0.6 m, m2 = 0.1 kg."""
    from payloadctl.sim import SimParams, random_step_schedule, simulate
    from payloadctl.smoothing import smooth_flight

    result = simulate(SimParams(payload="double", length=1.0, mass=0.2, length2=0.6, mass2=0.1),
                      random_step_schedule(150, seed=3), duration=150.0, seed=3)
    flight = smooth_flight(result.to_flight(ts=0.03), "loess", 20, "gaussian", 8)
    black = score(identify(flight, "dmdc", delays=60, rank=40, train_seconds=90.0), flight)
    assert black.nmae[1] < 0.03 and black.nmae[0] < 0.1, black.summary()
    # the single pendulum at its best effective length still misses the two-frequency swing
    white = min(score_whitebox(flight, 0.796, 0.3, length).nmae[1] for length in (1.0, 1.2, 1.4, 1.6))
    assert white > 2.5 * black.nmae[1]
