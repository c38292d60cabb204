"""From an identified model (or white-box estimates) to a sealed controller document.

    controller = to_controller(model)      # an identified LinearModel (an estimator's model_)
    runner = Runner(controller)            # accepted as it is, self-tests replayed

The workflow `export-mpc` runs: the model's stability check (spectral radius, optionally the
eigenvalues projected onto the unit circle), the structured model the MPC predicts with, the
MPC design (control.mpc.export_controller), the swing source, the checksum. No files.
"""

from __future__ import annotations

import warnings as _warnings
from dataclasses import dataclass, replace

from ..errors import DataError, SettingError
from ..linear import LinearModel, project_eigenvalues
from .document import HARD_LIMITS, SWING_ESTIMATOR_KEYS, seal, validate
from .mpc import DEFAULT_BOUNDS, DEFAULT_NOISE, DEFAULT_REFERENCE_ACCEL, cart_pendulum_model, export_controller
from .structured import NoPendulumFitError, structured_model

CONTROL_MODELS = ("structured", "identified")


class ControllerWarning(UserWarning):
    """A controller design that works but is questionable (e.g. a horizon shorter than half the swing period)."""


class UnstableModelError(DataError):
    """The identified model's prediction is unstable (its spectral radius exceeds 1 + tolerance)."""

    def __init__(self, radius: float, tolerance: float):
        super().__init__(f"the model's prediction is unstable (spectral radius {radius:.5f} > 1 + {tolerance:g})")
        self.radius, self.tolerance = radius, tolerance


class WrongWayModelError(DataError):
    """An input of the identified model moves its velocity output the wrong way (linear.wrong_way_inputs)."""


#: why an identified model gives no acceptable controller (design_controller's fallback then applies)
NO_CONTROLLER = (UnstableModelError, WrongWayModelError, NoPendulumFitError)


@dataclass
class Design:
    """A designed controller: the sealed document, the model the MPC predicts with, warnings, and
    `built_on` (also the document's provenance.built_on): {model: "identified" or "whitebox", reason}."""

    document: dict
    model: LinearModel
    warnings: list
    built_on: dict


def control_model_of(model, stabilise: bool = False, tolerance: float = 1e-3, provenance: dict | None = None) -> LinearModel:
    """The delay-embedded control model of an identified model, checked for stability.

    Parameters
    ----------
    model : LinearModel
        The identified model (a fitted estimator's `model_`).
    stabilise : bool
        Project eigenvalues outside the unit circle onto it instead of refusing the model.
    tolerance : float
        Spectral radius allowed above 1 before the model counts as unstable.
    provenance : dict, optional
        Extra provenance (the model file and its checksum).

    Returns
    -------
    LinearModel
        The model as the MPC designer takes it.

    Raises
    ------
    DataError
        An input moves its velocity output the wrong way (linear.wrong_way_inputs), or too many states.
    UnstableModelError
        The spectral radius exceeds 1 + `tolerance` and `stabilise` is off.
    """
    m = model
    if m.identification is None:
        raise SettingError("an identified model is needed (a fitted estimator's model_, or read_model's)")
    states = len(m.outputs) * m.delays
    if states > HARD_LIMITS["states_max"]:
        raise DataError(f"the model has {states} states, more than a controller may ({HARD_LIMITS['states_max']})")
    info = {"method": m.method, "delays": m.delays, "rank": m.rank, "table_sha256": m.provenance.get("table_sha256"),
            "source": m.provenance.get("source"), "windows": m.windows, **(provenance or {})}
    cm = replace(m, provenance=info)
    wrong = cm.wrong_way_inputs()
    if wrong:  # a poor model still predicts; a controller made from it would push the wrong way
        raise WrongWayModelError(wrong[0])
    radius = float(cm.eigenvalue_magnitudes[0])
    if radius > 1.0 + tolerance:
        if not stabilise:
            raise UnstableModelError(radius, tolerance)
        cm = project_eigenvalues(cm)
        cm.provenance["spectral_radius_before"] = radius
    return cm


def whitebox_model(mass_estimate: dict, length_estimate: dict, ts: float, provenance: dict | None = None) -> LinearModel:
    """The linearised pendulum on a cart (thesis Table 7.1) from mass and length estimates.

    Parameters
    ----------
    mass_estimate, length_estimate : dict
        Estimate documents (store.estimates): vehicle and payload mass [kg], cable length [m].
    ts : float
        Controller sample time [s].
    provenance : dict, optional
        Extra provenance (the estimate files and their checksums).

    Returns
    -------
    LinearModel
        State [vn, swing_n, swing_n_rate], input an_sp.
    """
    from ..whitebox.cart_pendulum import cart_pendulum

    damping = length_estimate.get("damping_per_s") or 0.0
    cable = float(length_estimate.get("effective_length_m") or length_estimate["cable_length_m"])
    A, B = cart_pendulum(float(mass_estimate["vehicle_mass_kg"]), float(mass_estimate["payload_mass_kg"]), cable, ts,
                         float(damping))
    info = {"method": "whitebox", "payload_mass_kg": mass_estimate["payload_mass_kg"],
            "vehicle_mass_kg": mass_estimate["vehicle_mass_kg"], "length_m": cable, "damping_per_s": damping,
            **(provenance or {})}
    return cart_pendulum_model(A, B, ts, 0.0, info)


def swing_source(estimator: dict | None) -> dict:
    """The controller's swing_source: "sensor", or "estimate" with the estimator of an
    estimate-swing table (its metadata `swing_estimator`, the swing replaced, a payload)."""
    if estimator is None:
        return {"swing_source": "sensor"}
    if not estimator.get("replaced") or not estimator.get("ratio", 0) > 0:
        raise DataError("the swing estimator must come from a flight whose swing was replaced by the estimate, "
                        "with a payload (mass ratio > 0)")
    return {"swing_source": "estimate", "swing_estimator": {k: float(estimator[k]) for k in SWING_ESTIMATOR_KEYS}}


def design_controller(model, *, control_model: str = "structured", horizon: int | None = None,
                      weights: dict | None = None, accel_limit: float = DEFAULT_BOUNDS["accel_limit"],
                      rate_limit: float = DEFAULT_BOUNDS["rate_limit"], swing_limit_deg=DEFAULT_BOUNDS["swing_limit_deg"],
                      stabilise: bool = False, stability_tolerance: float = 1e-3,
                      disturbance_std: float = DEFAULT_NOISE["disturbance_std"],
                      reference_accel: float | None = DEFAULT_REFERENCE_ACCEL,
                      swing_estimator: dict | None = None, provenance: dict | None = None,
                      fallback: LinearModel | None = None, reason: str | None = None,
                      solver: dict | None = None) -> Design:
    """`to_controller` with the control model, the warnings and what it was built on returned (what
    export-mpc reports). Where the identified model gives no acceptable controller (unstable, no
    pendulum fits it, or its structured pendulum is not its own swing mode) and `fallback` (a
    `whitebox_model`) is given, the controller is built on the white box instead; `reason` says
    why the model given is the one to build on; `solver` overrides mpc.DEFAULT_SOLVER's settings."""
    import osqp

    from .. import __version__

    if control_model not in CONTROL_MODELS:
        raise SettingError(f"the control model must be one of {', '.join(CONTROL_MODELS)}, got {control_model!r}",
                           setting="control_model")
    notes = []
    whitebox = model.identification is None
    if whitebox:
        cm, built_on = model, {"model": "whitebox", "reason": reason or "the white-box mass and length estimates"}
    else:
        built_on = {"model": "identified", "reason": reason or "the identified model given"}
        try:
            cm = control_model_of(model, stabilise, stability_tolerance, provenance)
            if "spectral_radius_before" in cm.provenance:
                notes.append(f"--stabilise projected the model's eigenvalues onto the unit circle (spectral radius "
                             f"{cm.provenance['spectral_radius_before']:.5f}): the controller predicts with a changed "
                             "model; fly it on the simulator before the vehicle")
            if control_model == "structured":
                cm = structured_model(cm)
        except NO_CONTROLLER as exc:
            if fallback is None:
                raise
            cm, whitebox = fallback, True
            built_on = {"model": "whitebox", "reason": f"fallback: {exc.message}"}
    cm.provenance.update(payloadctl_version=__version__, osqp_version=osqp.__version__, built_on=built_on)
    doc, warned = export_controller(
        cm, horizon=horizon, weights=weights,
        bounds={"accel_limit": accel_limit, "rate_limit": rate_limit, "swing_limit_deg": swing_limit_deg},
        noise={"disturbance_std": disturbance_std or None}, with_lqr=whitebox, reference_accel=reference_accel,
        solver=solver)
    doc.update(swing_source(swing_estimator))
    sealed = seal(doc)
    validate(sealed)
    return Design(sealed, cm, notes + warned, built_on)


def to_controller(model, **options) -> dict:
    """A sealed controller document for the onboard runner (`Runner(document)`), from an identified model.

    Parameters
    ----------
    model : LinearModel
        The identified model (with its identification: an estimator's `model_`, read_model's), or a
        white-box control model (`whitebox_model`, with an LQR gain).
    **options
        control_model ("structured" or "identified"), horizon [steps], weights, accel_limit
        [m/s^2], rate_limit [m/s^3], swing_limit_deg ("auto", None or degrees), stabilise,
        stability_tolerance, disturbance_std [m/s^2 per step], reference_accel [m/s^2],
        swing_estimator (an estimate-swing table's `swing_estimator` metadata), provenance.

    Returns
    -------
    dict
        The controller document, checksummed; `store.controller.write_controller` writes it.
    """
    design = design_controller(model, **options)
    for text in design.warnings:
        _warnings.warn(text, ControllerWarning, stacklevel=2)
    return design.document
