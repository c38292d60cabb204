"""Payload mass from the extra hover thrust (thesis sec. 4.3.1), by recursive least squares.

With thrust T(u) of the normalised hover thrust u (linear, or PX4's THR_MDL_FAC curve
T = (1 - f) u + f u^2), every hover sample gives a mass observation

    y_k = m_q * (T(u_k) / T(u_ref) - 1)                                     [kg]

with u_ref the bare vehicle's hover thrust. RLS with forgetting factor `forgetting` fits
y_k = phi_k^T theta, phi_k = [1] (plain), or [1, t_k - t_0] with `sag="trend"`: the battery
sags during a flight, so the hover thrust creeps up; the trend term absorbs that drift and
the intercept is the mass at take-off, compared with the reference's take-off hover thrust.

Battery voltage: an ESC drives its motor at duty u times the battery voltage V, so motor speed,
and with it thrust, is a function of u V (for any thrust curve), not of u alone. Where both
flights log the voltage, `compensate_voltage` replaces u by the effective throttle
u V / V_ref (V_ref the reference flight's median voltage), which stays constant over a hover
as the battery sags and compares flights flown on batteries in different states.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

import numpy as np

from ..battery import implausible_voltage
from ..errors import DataError, SettingError
from ..profile import updated_document

SAG_MODELS = ("none", "trend")


def thrust(u: np.ndarray, thr_mdl_fac: float = 0.0) -> np.ndarray:
    """Relative static thrust of normalised command u: PX4's model (1 - f) u + f u^2 (f = 0: linear)."""
    return (1.0 - thr_mdl_fac) * u + thr_mdl_fac * u * u


@dataclass
class HoverSamples:
    """The hover-thrust samples an estimate uses: time [s], hover thrust [1], battery voltage [V]
    (None where not logged), and how many were dropped."""

    time: np.ndarray
    hover_thrust: np.ndarray
    total: int
    dropped_invalid: int
    dropped_settling: int
    dropped_manoeuvre: int
    voltage: np.ndarray | None = None


def hover_samples(time, hover_thrust, accel_sp=None, settle_s: float = 10.0, max_accel: float = 1.0,
                  voltage=None) -> HoverSamples:
    """Valid (finite, positive) samples, `settle_s` [s] after the first valid one (PX4's estimator
    converging), and, when `accel_sp` is given, only where the acceleration setpoint's norm is
    below `max_accel` (hover, not manoeuvring). With `voltage`, a sample also needs a finite
    positive voltage.

    Parameters
    ----------
    time : array_like, shape (N,)
        Sample times [s].
    hover_thrust : array_like, shape (N,)
        PX4's hover-thrust estimate [0..1].
    accel_sp : array_like, shape (N, 3), optional
        Acceleration setpoints [m/s^2].
    settle_s : float
        Seconds skipped after the first valid sample [s].
    max_accel : float
        Largest setpoint norm counted as hover [m/s^2].
    voltage : array_like, shape (N,), optional
        Battery voltage [V].

    Returns
    -------
    HoverSamples
    """
    time = np.asarray(time, float)
    u = np.asarray(hover_thrust, float)
    valid = np.isfinite(u) & (u > 0) & (u < 1)
    if voltage is not None:
        voltage = np.asarray(voltage, float)
        valid &= np.isfinite(voltage) & (voltage > 0)
    if not valid.any():
        raise DataError("the table has no valid hover_thrust samples" + (" with a battery voltage" if voltage is not None else ""))
    settled = valid & (time >= time[valid][0] + settle_s)
    keep = settled
    if accel_sp is not None:
        a = np.asarray(accel_sp, float)
        calm = np.all(np.isfinite(a), axis=1) & (np.linalg.norm(np.nan_to_num(a), axis=1) < max_accel)
        keep = settled & calm
    if keep.sum() < 10:
        raise DataError(
            f"only {int(keep.sum())} hover samples left after dropping invalid, the first {settle_s:g} s "
            f"and manoeuvres (|a_sp| >= {max_accel:g} m/s^2); need at least 10"
        )
    return HoverSamples(time[keep], u[keep], len(u), int((~valid).sum()),
                        int((valid & ~settled).sum()), int((settled & ~keep).sum()),
                        None if voltage is None else voltage[keep])


def compensate_voltage(samples: HoverSamples, v_ref: float) -> HoverSamples:
    """The samples with the hover thrust replaced by the effective throttle u V / v_ref [1]
    (module docstring); v_ref [V] is the voltage the thrust curve refers to."""
    if samples.voltage is None:
        raise DataError("no battery voltage to compensate the hover thrust with")
    if not (np.isfinite(v_ref) and v_ref > 0):
        raise DataError(f"reference battery voltage must be positive, got {v_ref}")
    return dataclasses.replace(samples, hover_thrust=samples.hover_thrust * samples.voltage / v_ref)


def reference_hover_thrust(samples: HoverSamples, sag: str = "none") -> float:
    """The bare vehicle's hover thrust from a no-load flight: median, or the take-off value of a linear trend."""
    if sag == "trend":
        basis = np.stack([np.ones_like(samples.time), samples.time - samples.time[0]], 1)
        coef, *_ = np.linalg.lstsq(basis, samples.hover_thrust, rcond=None)
        return float(coef[0])
    return float(np.median(samples.hover_thrust))


def rls(phi: np.ndarray, y: np.ndarray, forgetting: float = 1.0, p0: float = 1e6):
    """Recursive least squares with exponential forgetting (0 < forgetting <= 1).

    Returns theta history (samples, params) and the final covariance factor (params, params)
    (the parameter covariance is sigma^2 * covariance)."""
    n, k = phi.shape
    theta = np.zeros(k)
    covariance = np.eye(k) * p0
    history = np.empty((n, k))
    for i in range(n):
        f = phi[i]
        covariance_f = covariance @ f
        gain = covariance_f / (forgetting + f @ covariance_f)
        theta = theta + gain * (y[i] - f @ theta)
        covariance = (covariance - np.outer(gain, covariance_f)) / forgetting
        history[i] = theta
    return history, covariance


@dataclass
class MassEstimate:
    payload_mass_kg: float
    std_kg: float
    vehicle_mass_kg: float
    hover_thrust_ref: float
    thr_mdl_fac: float
    sag: str
    forgetting: float
    samples_used: int
    samples_total: int
    sag_rate_kg_per_s: float | None
    median_ratio_kg: float
    #: convergence: time [s] and payload-mass estimate [kg] after each sample
    time: np.ndarray
    history_kg: np.ndarray


def thrust_curve_factor(profile, meta: dict, override: float | None = None) -> tuple[float, str]:
    """The thrust-curve factor f of T = (1-f) u + f u^2 and where it comes from: `override`, else
    (profile thrust model "px4") the profile's measured thr_mdl_fac, else the log's THR_MDL_FAC
    parameter (ingest keeps the ULog's parameters in `meta`); a "linear" model has f = 0.
    DataError when the px4 model finds neither, SettingError when f is outside [0, 1]."""
    if override is not None:
        fac, source = float(override), "command line"
    elif profile.thrust_model == "px4":
        logged = meta.get("px4_parameters", {}).get("THR_MDL_FAC")
        if profile.thr_mdl_fac is not None:
            fac, source = profile.thr_mdl_fac, "profile [thrust] thr_mdl_fac"
        elif logged is not None:
            fac, source = float(logged), "log parameter THR_MDL_FAC"
        else:
            raise DataError("thrust model px4 needs THR_MDL_FAC in the log or [thrust] thr_mdl_fac in the profile")
    else:
        fac, source = 0.0, "linear"
    if not 0 <= fac <= 1:
        raise SettingError(f"thrust curve factor must be in [0, 1], got {fac}")
    return fac, source


#: thrust-curve sources that are assumptions, not measurements of this vehicle's curve: the mass
#: is then uncertain over every factor f in [0, 1] (linear to quadratic thrust)
UNCALIBRATED_CURVES = ("linear", "log parameter THR_MDL_FAC")


def thrust_curve_range(samples: HoverSamples, vehicle_mass_kg: float, hover_thrust_ref: float, sag: str = "none",
                       forgetting: float = 1.0) -> tuple[float, float]:
    """The payload masses [kg] under a linear (f = 0) and a quadratic (f = 1) thrust curve, the two
    ends of what an uncalibrated curve allows (thesis sec. 4.3.1's linear thrust is one end)."""
    ends = [estimate_payload_mass(samples, vehicle_mass_kg, hover_thrust_ref, f, sag, forgetting).payload_mass_kg
            for f in (0.0, 1.0)]
    return min(ends), max(ends)


def estimate_payload_mass(samples: HoverSamples, vehicle_mass_kg: float, hover_thrust_ref: float,
                          thr_mdl_fac: float = 0.0, sag: str = "none", forgetting: float = 1.0) -> MassEstimate:
    """Payload mass [kg] by RLS on the per-sample mass observations (module docstring).

    Parameters
    ----------
    samples : HoverSamples
        The hover samples (`hover_samples`).
    vehicle_mass_kg : float
        The bare vehicle's mass [kg].
    hover_thrust_ref : float
        The bare vehicle's hover thrust [0..1].
    thr_mdl_fac : float
        PX4's THR_MDL_FAC thrust-curve factor.
    sag : str
        Battery-sag model: "none" or "trend" (a linear drift of the observations).
    forgetting : float
        RLS forgetting factor in (0, 1].

    Returns
    -------
    MassEstimate
    """
    if sag not in SAG_MODELS:
        raise SettingError(f"unknown sag model {sag!r} (choose from {', '.join(SAG_MODELS)})", setting="sag")
    if not 0 < forgetting <= 1:
        raise SettingError(f"forgetting factor must be in (0, 1], got {forgetting}", setting="forgetting")
    if not 0 < hover_thrust_ref < 1:
        raise DataError(f"reference hover thrust must be between 0 and 1, got {hover_thrust_ref}")
    ref = thrust(np.asarray(hover_thrust_ref), thr_mdl_fac)
    y = vehicle_mass_kg * (thrust(samples.hover_thrust, thr_mdl_fac) / ref - 1.0)
    t = samples.time - samples.time[0]
    phi = np.ones((len(y), 1)) if sag == "none" else np.stack([np.ones_like(t), t], 1)
    history, covariance = rls(phi, y, forgetting)
    theta = history[-1]
    resid = y - phi @ theta
    # samples are strongly correlated (PX4's estimator is a filter): inflate by the lag-1 autocorrelation
    r = resid - resid.mean()
    rho = float(np.clip(np.dot(r[1:], r[:-1]) / max(np.dot(r, r), 1e-300), 0.0, 0.999))
    dof = max(len(y) - phi.shape[1], 1)
    sigma2 = float(np.dot(resid, resid) / dof)
    std = float(np.sqrt(sigma2 * covariance[0, 0] * (1 + rho) / (1 - rho)))
    return MassEstimate(
        payload_mass_kg=float(theta[0]), std_kg=std, vehicle_mass_kg=float(vehicle_mass_kg),
        hover_thrust_ref=float(hover_thrust_ref), thr_mdl_fac=float(thr_mdl_fac), sag=sag,
        forgetting=float(forgetting), samples_used=len(y), samples_total=samples.total,
        sag_rate_kg_per_s=None if sag == "none" else float(theta[1]),
        median_ratio_kg=float(vehicle_mass_kg * (np.median(samples.hover_thrust) / hover_thrust_ref - 1.0)),
        time=samples.time, history_kg=history[:, 0],
    )


def never_negative(est: MassEstimate) -> MassEstimate:
    """`est` with a negative payload mass within 3 standard deviations of zero read as no payload
    (0 kg); DataError for one further below: the hover thrust fell under the bare vehicle's, which
    no payload does (a wrong reference flight, thrust curve or battery voltage)."""
    if est.payload_mass_kg >= 0:
        return est
    if est.payload_mass_kg + 3.0 * est.std_kg < 0:
        raise DataError(f"the hover thrust is below the no-load reference's: a payload of {est.payload_mass_kg:.3f} "
                        f"+/- {est.std_kg:.3f} kg is no estimate (wrong reference flight, thrust curve or battery voltage?)")
    return dataclasses.replace(est, payload_mass_kg=0.0)


def calibrate_thrust_curve(samples: HoverSamples, vehicle_mass_kg: float, hover_thrust_ref: float,
                           known_payload_kg: float, sag: str = "none", forgetting: float = 1.0) -> float:
    """The thrust-curve factor f in [0, 1] for which a flight with a known payload [kg] is estimated
    exactly (bisection: the estimate grows with f when the payload raises the hover thrust)."""
    def error(f):
        return estimate_payload_mass(samples, vehicle_mass_kg, hover_thrust_ref, f, sag, forgetting).payload_mass_kg - known_payload_kg
    lo, hi = 0.0, 1.0
    e_lo, e_hi = error(lo), error(hi)
    if e_lo * e_hi > 0:
        raise DataError(f"no thrust-curve factor in [0, 1] explains a {known_payload_kg:g} kg payload "
                        f"(estimates {e_lo + known_payload_kg:.3f} to {e_hi + known_payload_kg:.3f} kg)")
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        e_mid = error(mid)
        if e_mid * e_lo > 0:
            lo, e_lo = mid, e_mid
        else:
            hi = mid
    return 0.5 * (lo + hi)


def _has_voltage(flight) -> bool:
    return "battery_v" in flight.data.columns and bool(flight.data["battery_v"].notna().any())


def _flight_hover(flight, settle_s: float, max_accel: float, name: str, voltage: bool) -> HoverSamples:
    accel = None
    if all(c in flight.data.columns for c in ("an_sp", "ae_sp", "ad_sp")) and max_accel > 0:
        accel = flight.data[["an_sp", "ae_sp", "ad_sp"]].to_numpy(float)
    try:
        return hover_samples(flight.data["time"].to_numpy(float), flight.column("hover_thrust", "the mass estimate"),
                             accel, settle_s, max_accel, flight.data["battery_v"].to_numpy(float) if voltage else None)
    except DataError as exc:
        raise DataError(exc.message, name) from None


def _no_compensation(flight, reference, names, wanted: bool) -> str | None:
    """Why the battery voltage cannot compensate the hover thrust, None where it can."""
    if not wanted:
        return "voltage compensation off"
    if reference is None:
        return "the reference is the profile's hover_thrust_noload, which has no battery voltage"
    pairs = tuple(zip(names, (flight, reference)))
    lacking = [name for name, f in pairs if not _has_voltage(f)]
    scaled = [name for name, f in pairs if f.meta.get("px4_parameters", {}).get("MC_BAT_SCALE_EN")]
    if scaled:  # PX4 multiplies its thrust by battery_status.scale after the hover-thrust estimator
        return f"PX4 battery scaling (MC_BAT_SCALE_EN) already compensates the hover thrust of {' and '.join(dict.fromkeys(scaled))}"
    return f"no battery_v in {' nor '.join(dict.fromkeys(lacking))}" if lacking else None


@dataclass
class MassReport:
    """What `estimate_mass` found: the estimate, where its inputs came from, and the
    `payloadctl.mass-estimate` document (`to_dict`, docs/formats.md)."""

    estimate: MassEstimate
    samples: HoverSamples
    thrust_curve_source: str
    reference: str
    voltage_compensation: dict
    settle_seconds: float
    max_accel_m_s2: float
    table: dict
    true_mass_kg: float | None = None
    #: the profile document with the calibrated thrust curve (`known_payload_kg`), else None
    calibrated_profile: dict | None = field(default=None, repr=False)
    #: payload masses [kg] at f = 0 and f = 1 where the thrust curve is uncalibrated (UNCALIBRATED_CURVES), else None
    thrust_curve_kg: tuple | None = None

    @property
    def std_kg(self) -> float:
        """The mass uncertainty [kg]: the estimate's statistical std and, where the thrust curve is
        uncalibrated, half the range its factor f in [0, 1] allows, in quadrature."""
        curve = 0.0 if self.thrust_curve_kg is None else 0.5 * (self.thrust_curve_kg[1] - self.thrust_curve_kg[0])
        return float(np.hypot(self.estimate.std_kg, curve))

    def to_dict(self) -> dict:
        """The estimate document (schema payloadctl.mass-estimate without its header).

        Returns
        -------
        dict
        """
        est, samples = self.estimate, self.samples
        doc = {
            "payload_mass_kg": est.payload_mass_kg, "std_kg": self.std_kg, "statistical_std_kg": est.std_kg,
            "thrust_curve_calibrated": self.thrust_curve_kg is None,
            "thrust_curve_range_kg": None if self.thrust_curve_kg is None else list(self.thrust_curve_kg),
            "vehicle_mass_kg": est.vehicle_mass_kg,
            "hover_thrust_reference": est.hover_thrust_ref, "reference": self.reference,
            "thr_mdl_fac": est.thr_mdl_fac, "thrust_curve_source": self.thrust_curve_source, "sag": est.sag,
            "sag_rate_kg_per_s": est.sag_rate_kg_per_s, "forgetting": est.forgetting,
            "median_ratio_kg": est.median_ratio_kg, "voltage_compensation": dict(self.voltage_compensation),
            "samples_used": est.samples_used, "samples_total": est.samples_total,
            "samples_dropped": {"invalid": samples.dropped_invalid, "settling": samples.dropped_settling,
                                "manoeuvre": samples.dropped_manoeuvre},
            "settle_seconds": self.settle_seconds, "max_accel_m_s2": self.max_accel_m_s2,
            "table": dict(self.table),
        }
        if self.true_mass_kg is not None:
            doc["error_kg"] = est.payload_mass_kg - self.true_mass_kg
        return doc


def estimate_mass(flight, profile, reference=None, *, thr_mdl_fac: float | None = None, sag: str = "none",
                  forgetting: float = 1.0, settle_s: float = 10.0, max_accel: float = 1.0,
                  voltage_compensation: bool = True, known_payload_kg: float | None = None,
                  true_mass_kg: float | None = None, names=("flight table", "reference table", "profile")) -> MassReport:
    """Payload mass [kg] of a flight from its extra hover thrust over a no-load reference (thesis sec. 4.3.1).

    The reference hover thrust comes from the no-load `reference` flight, else the profile's
    [thrust] hover_thrust_noload; the thrust curve from `thrust_curve_factor`, or, with
    `known_payload_kg`, calibrated on this flight (`calibrate_thrust_curve`). The battery voltage
    compensates the hover thrust where both flights log it and PX4 did not already scale it.

    Parameters
    ----------
    flight : Flight
        The loaded flight, with hover_thrust (and an_sp, ae_sp, ad_sp, battery_v where logged).
    profile : Profile
        The vehicle profile: vehicle mass [kg], thrust model.
    reference : Flight, optional
        A no-load flight of the same vehicle.
    thr_mdl_fac : float, optional
        Thrust-curve factor f in T = (1-f) u + f u^2 [1], overriding the profile and the log.
    sag : str
        Battery-sag model: "none" or "trend".
    forgetting : float
        RLS forgetting factor in (0, 1].
    settle_s : float
        Seconds dropped after the first valid sample [s].
    max_accel : float
        Largest acceleration-setpoint norm counted as hover [m/s^2]; 0 keeps all.
    voltage_compensation : bool
        Compare effective throttles u V / V_ref where the voltage allows it.
    known_payload_kg : float, optional
        A known payload [kg]: calibrate the thrust curve on it (`MassReport.calibrated_profile`).
    true_mass_kg : float, optional
        A known payload [kg] to report the error against.
    names : tuple of str
        How errors and the document name the flight, the reference and the profile (their paths).

    Returns
    -------
    MassReport
    """
    if known_payload_kg is not None and not known_payload_kg > 0:
        raise SettingError(f"the known payload must be a positive mass [kg], got {known_payload_kg}", setting="known_payload_kg")
    name, ref_name, profile_name = names
    try:
        fac, fac_source = thrust_curve_factor(profile, flight.meta, thr_mdl_fac)
    except DataError as exc:
        raise DataError(exc.message, profile_name) from None
    if reference is None and profile.hover_thrust_noload is None:
        raise SettingError("the mass estimate needs a no-load reference flight or [thrust] hover_thrust_noload in the profile", setting="reference")
    why_not = _no_compensation(flight, reference, names[:2], voltage_compensation)
    samples = _flight_hover(flight, settle_s, max_accel, name, why_not is None)
    compensation = {"applied": why_not is None, "reason": why_not or "battery_v in both tables", "v_ref_v": None}
    if reference is not None:
        ref_samples = _flight_hover(reference, settle_s, max_accel, ref_name, why_not is None)
        if why_not is None:
            for samples_of, table_name in ((samples, name), (ref_samples, ref_name)):
                problem = implausible_voltage(samples_of.voltage, profile.battery_cells)
                if problem is not None:
                    raise DataError(f"battery_v is implausible: {problem}; fix the log or the profile's "
                                    "[battery] cells, or compare without voltage compensation", table_name)
            v_ref = float(np.median(ref_samples.voltage))
            compensation.update(v_ref_v=v_ref, table_median_v=float(np.median(samples.voltage)))
            samples, ref_samples = compensate_voltage(samples, v_ref), compensate_voltage(ref_samples, v_ref)
        hover_ref, ref_source = reference_hover_thrust(ref_samples, sag), ref_name
    else:
        hover_ref, ref_source = profile.hover_thrust_noload, "profile [thrust] hover_thrust_noload"
    calibrated = None
    try:
        if known_payload_kg is not None:
            fac = calibrate_thrust_curve(samples, profile.vehicle_mass_kg, hover_ref, known_payload_kg, sag, forgetting)
            fac_source = f"calibrated on {name} with a {known_payload_kg:g} kg payload"
            calibrated = updated_document(profile.document, "thrust", model="px4", thr_mdl_fac=fac)
        est = never_negative(estimate_payload_mass(samples, profile.vehicle_mass_kg, hover_ref, fac, sag, forgetting))
        curve = (thrust_curve_range(samples, profile.vehicle_mass_kg, hover_ref, sag, forgetting)
                 if fac_source in UNCALIBRATED_CURVES else None)
    except DataError as exc:
        raise DataError(exc.message, name) from None
    return MassReport(est, samples, fac_source, ref_source, compensation, settle_s, max_accel,
                      {"path": name, "sha256": flight.meta.get("sha256")}, true_mass_kg, calibrated, curve)
