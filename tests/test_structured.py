"""The structured control model: the pendulum's laws, the fit recovering known parameters from
another model's responses, both axes from a north-only model, and the runner's reference ramp."""

from __future__ import annotations

import math

import numpy as np
import pytest

from payloadctl.constants import GRAVITY
from payloadctl.control.mpc import export_controller
from payloadctl.linear import LinearModel, delay_model
from payloadctl.control.structured import axis_matrices, continuous_axis, fit_axis, response, structured_model
from payloadctl.runner import Runner
from payloadctl.store.controller import seal

from mpc_helpers import arx_delay_model

TRUTH = {"tau_s": 0.06, "omega_rad_s": 3.3, "damping_ratio": 0.01, "k_mps2_rad": 2.46}


def truth_axis(ts=0.03):
    return axis_matrices(TRUTH["tau_s"], TRUTH["omega_rad_s"], TRUTH["damping_ratio"], TRUTH["k_mps2_rad"], ts)


def test_steady_acceleration_leans_the_payload_along_the_apparent_gravity():
    """At a constant acceleration a the swing settles at -a/g and the vehicle accelerates at a."""
    A, B, _ = continuous_axis(0.06, 3.0, 0.2, 2.0)
    # the steady state of (v', a, theta, theta') under u = a: a = u, theta'' = 0, v' = a
    a = 1.5
    theta = -a / GRAVITY
    x = np.array([0.0, a, theta, 0.0])
    dx = A @ x + B[:, 0] * a
    assert dx[1] == pytest.approx(0.0) and dx[3] == pytest.approx(0.0, abs=1e-12)
    assert dx[0] == pytest.approx(a)


def test_fit_recovers_the_parameters_of_a_known_axis():
    """The fit of a model whose pulse responses are the structured axis itself finds its parameters."""
    A, B, C = truth_axis()
    fit = fit_axis(A, B, C, 0.03, 0, 1, 0)
    assert fit["omega_rad_s"] == pytest.approx(TRUTH["omega_rad_s"], rel=1e-3)
    assert fit["tau_s"] == pytest.approx(TRUTH["tau_s"], rel=1e-2)
    assert fit["k_mps2_rad"] == pytest.approx(TRUTH["k_mps2_rad"], rel=1e-2)
    assert fit["damping_ratio"] == pytest.approx(TRUTH["damping_ratio"], abs=2e-3)
    assert fit["fit_nrmse"] < 1e-3


def test_fit_ignores_a_drifting_velocity_response():
    """A model whose velocity leaks away (what DMDc learns from PID-flown data) still gives the
    pendulum's swing mode and coupling: the momentum law pins the velocity channel."""
    A, B, C = truth_axis()
    leaky = A.copy()
    leaky[0, 0] = 0.995  # velocity decays with a 6 s time constant
    fit = fit_axis(leaky, B, C, 0.03, 0, 1, 0)
    assert fit["omega_rad_s"] == pytest.approx(TRUTH["omega_rad_s"], rel=0.02)
    assert fit["k_mps2_rad"] == pytest.approx(TRUTH["k_mps2_rad"], rel=0.25)


def test_north_only_model_gives_both_axes():
    """A north-only delay model (an exact ARX form of the true axis) gives a block-diagonal
    two-axis model whose east axis is the north fit, with the north u_bar and zero east."""
    A, B, C = truth_axis()
    q = 4
    Ad, Bd = arx_delay_model(A, B, C, q, samples=4000)
    model = structured_model(delay_model(Ad, Bd, ["vn", "swing_n"], ["an_sp"], 0.03, [-0.1], q))
    assert model.inputs == ["an_sp", "ae_sp"] and model.outputs == ["vn", "ve", "swing_n", "swing_e"]
    assert model.u_bar.tolist() == [-0.1, 0.0]
    fits = model.provenance["structured_fit"]
    assert fits[0] == fits[1] and fits[0]["omega_rad_s"] == pytest.approx(TRUTH["omega_rad_s"], rel=1e-3)
    assert np.allclose(model.A[:4, 4:], 0) and np.allclose(model.A[:4, :4], model.A[4:, 4:])
    pulse = np.r_[np.ones(30), np.zeros(200)]
    north = response(model.A, model.B[:, [0]], model.C, pulse)
    assert np.allclose(north[:, [1, 3]], 0)  # north input moves neither east output
    assert np.allclose(north[:, [0, 2]], response(A, B, C, pulse), atol=1e-3)
    # its controller holds east velocity: drifting east at 0.5 m/s it brakes east, not north
    doc, _ = export_controller(model)
    runner = Runner(seal(doc))
    signals = {"vn": 0.0, "ve": 0.5, "swing_n": 0.0, "swing_e": 0.0, "vn_sp": 0.0, "ve_sp": 0.0}
    for _ in range(5):
        command = runner.command(signals)
    assert command["ae_sp"] < -0.05 and abs(command["an_sp"] + 0.1) < 0.01  # north: u_bar only


def test_runner_tracks_a_ramp_toward_the_reference():
    """With a reference generator the runner's QP sees r_k = g + clip(r - g, +-a k ts) from the
    measured velocity, advancing one step per tick; without one it sees the reference itself."""
    A, B, C = truth_axis()

    cm = LinearModel(A, B, C, np.array([[1.0, 0], [0, 0], [0, 1], [0, 0]]), ["vn", "swing_n"], ["an_sp"], 0.03,
                      np.zeros(1), "state", None, ["vn", "an", "swing_n", "swing_n_rate"])
    doc, _ = export_controller(cm, horizon=40, reference_accel=1.0)
    runner = Runner(seal(doc))
    runner.update_state({"vn": 0.5, "swing_n": 0.0})
    ramp = runner.trajectory([2.0])
    assert ramp.shape == (40, 1)
    assert ramp[0, 0] == pytest.approx(0.5 + 0.03) and ramp[-1, 0] == pytest.approx(0.5 + 1.2)
    assert runner.trajectory([2.0])[0, 0] == pytest.approx(0.5 + 0.06)
    assert runner.trajectory([0.5])[-1, 0] == pytest.approx(0.5)  # back down to a nearer reference
    held, _ = export_controller(cm, horizon=40, reference_accel=None)
    assert held["reference"] is None
    assert Runner(seal(held)).trajectory([2.0]).tolist() == [2.0]
    # a step tracked through the ramp swings less than the step itself on the true plant
    peaks = []
    for document in (doc, held):
        r = Runner(seal(document))
        x, worst = np.zeros(4), 0.0
        for _ in range(300):
            u = r.tick({"vn": x[0], "swing_n": x[2]}, [2.0])
            x = A @ x + B[:, 0] * u[0]
            worst = max(worst, abs(x[2]))
        peaks.append(math.degrees(worst))
        assert x[0] == pytest.approx(2.0, abs=0.02)
    assert peaks[0] < 0.8 * peaks[1]  # the held step meets the soft 10.5 deg bound; the 1 m/s^2 ramp leans about 6 deg


def test_fit_refuses_a_model_that_is_no_pendulum():
    """A model whose velocity answers an acceleration pulse backwards fits no structured axis:
    export refuses it (DataError) instead of controlling with a failed fit."""
    from payloadctl.errors import DataError

    A, B, C = truth_axis()
    backwards = C.copy()
    backwards[0] *= -1
    with pytest.raises(DataError, match="do not fit a pendulum"):
        fit_axis(A, B, backwards, 0.03, 0, 1, 0)
    assert fit_axis(A, B, C, 0.03, 0, 1, 0)["fit_nrmse"] < 1e-3  # the same axis the right way round fits


def test_refusal_names_a_smeared_swing_mode():
    """An averaged model (search's ensemble) smears the swing mode into a well-damped one: the
    refusal says so with the mode's frequency and damping (0.53 Hz, 0.25 here), not only a residual."""
    from payloadctl.errors import DataError

    A, B, C = axis_matrices(0.06, 3.3, 0.25, 2.46, 0.03)  # damping 0.25: no lightly damped mode
    with pytest.raises(DataError, match=r"no lightly damped swing mode .* 0\.509 Hz damping 0\.25 \(100% of the swing"):
        fit_axis(A, B, C, 0.03, 0, 1, 0)
