"""Cable length from the swing (thesis sec. 4.3.2 and an equation-error regression).

- `fft_length`: the thesis's method. Single-sided amplitude spectrum of the swing angle after
  a velocity step (the first `skip_s` seconds excluded, mean removed), zero-padded to
  <= 0.01 Hz bins, dominant peak between the frequencies of 3 m and 0.2 m pendulums, then
  eq. 4.3, omega^2 = g / l * (m_q + m_p) / m_q. With several steps in a flight, the spectra of
  the segments between steps are averaged. Added: parabolic interpolation of the peak between
  bins, and a second peak outside the dominant one's lobes (a strong, faster one ->
  double-pendulum-like, sec. 4.6.9).
- `regression_length`: the pendulum on a moving pivot, l * th'' + c * th' + g * sin(th) =
  -a * cos(th), a the pivot's horizontal acceleration; least squares for l and c over the
  whole flight. One Savitzky-Golay smoother on swing and velocity, then the same difference
  operators for every derivative, so the filtered signals obey the same equation. Written
  with th'' as the regressand (it carries the sensor noise twice differentiated; as a
  regressor it would bias l low), plus a constant (swing-angle offset from a tilted attitude
  estimate, mean wind) and a term in the vehicle velocity (the payload's air drag relative
  to the mean wind): in simulation with 2 m/s gusty wind these take the bias from 9 % to 2 %.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..errors import DataError, SettingError
from ..profile import updated_document

#: gravity [m/s^2] as the thesis's MATLAB takes it (eq. 4.3), not the standard constants.GRAVITY
GRAVITY_THESIS = 9.81
#: pendulum lengths bounding the FFT search band [m] (thesis sec. 4.3.2)
LONGEST_M, SHORTEST_M = 3.0, 0.2
RESOLUTION_HZ = 0.01


def pendulum_frequency_hz(length_m, vehicle_mass_kg: float, payload_mass_kg: float):
    """Eq. 4.3: natural frequency [Hz] of a payload on a cable of `length_m` under a free vehicle."""
    ratio = (vehicle_mass_kg + payload_mass_kg) / vehicle_mass_kg
    return np.sqrt(GRAVITY_THESIS / np.asarray(length_m, float) * ratio) / (2 * np.pi)


def length_from_frequency(freq_hz, vehicle_mass_kg: float, payload_mass_kg: float):
    """Eq. 4.3 solved for l [m]."""
    ratio = (vehicle_mass_kg + payload_mass_kg) / vehicle_mass_kg
    return GRAVITY_THESIS / (2 * np.pi * np.asarray(freq_hz, float)) ** 2 * ratio


def velocity_steps(velocity_sp: np.ndarray, ts: float, min_step: float = 0.3, ramp_s: float = 1.0):
    """(first, last) sample indices of each setpoint ramp with a net change of at least `min_step` [m/s].

    A sample moves when the setpoint changes faster than `min_step` per `ramp_s` seconds;
    moving samples less than `ramp_s` apart form one step."""
    v = np.asarray(velocity_sp, float)
    gap = max(1, int(round(ramp_s / ts)))
    idx = np.flatnonzero(np.abs(np.diff(v)) > min_step * ts / ramp_s)
    steps, i = [], 0
    while i < len(idx):
        j = i
        while j + 1 < len(idx) and idx[j + 1] - idx[j] <= gap:
            j += 1
        first, last = int(idx[i]), int(idx[j]) + 1
        if abs(v[last] - v[first]) >= min_step:
            steps.append((first, last))
        i = j + 1
    return steps


@dataclass
class Spectrum:
    freq_hz: np.ndarray
    amplitude: np.ndarray  # single-sided amplitude [rad], averaged over the segments
    segments: list  # (start, stop) sample indices used
    band_hz: tuple


@dataclass
class LengthEstimate:
    method: str
    effective_length_m: float
    peaks_hz: list
    damping_per_s: float | None = None
    residual: float | None = None
    r_squared: float | None = None
    double_pendulum_like: bool = False
    segments: int = 0
    samples: int = 0
    spectrum: Spectrum | None = field(default=None, repr=False)
    #: regression only: the fitted equation's two sides, for plots
    fit: dict | None = field(default=None, repr=False)


def swing_spectrum(swing: np.ndarray, velocity_sp: np.ndarray, ts: float, vehicle_mass_kg: float,
                   payload_mass_kg: float, skip_s: float = 3.0, min_step: float = 0.3) -> Spectrum:
    """Averaged single-sided amplitude spectrum of the swing after each velocity step (zero-padded)."""
    band = (float(pendulum_frequency_hz(LONGEST_M, vehicle_mass_kg, payload_mass_kg)),
            float(pendulum_frequency_hz(SHORTEST_M, vehicle_mass_kg, payload_mass_kg)))
    steps = velocity_steps(velocity_sp, ts, min_step)
    if not steps:
        raise DataError(f"no velocity step (setpoint change >= {min_step:g} m/s) in the flight: "
                        "the FFT method needs the free swing after a step")
    starts = [end + int(round(skip_s / ts)) for _, end in steps]
    stops = [s for s, _ in steps[1:]] + [len(swing)]
    min_len = int(np.ceil(1.0 / band[0] / ts))  # one period of the longest pendulum searched
    segments = [(a, b) for a, b in zip(starts, stops) if b - a >= min_len]
    if not segments:
        longest = max(b - a for a, b in zip(starts, stops)) * ts
        raise DataError(f"every segment after a step is too short: longest {max(longest, 0):.2f} s after skipping "
                        f"{skip_s:g} s, need {min_len * ts:.2f} s (one period at the lowest frequency searched, "
                        f"{band[0]:.3f} Hz)")
    n_fft = max(int(np.ceil(1.0 / (RESOLUTION_HZ * ts))), max(b - a for a, b in segments))
    freq = np.fft.rfftfreq(n_fft, ts)
    amplitude = np.zeros(len(freq))
    for a, b in segments:
        x = swing[a:b] - np.mean(swing[a:b])
        spec = np.abs(np.fft.rfft(x, n_fft)) / (b - a)
        spec[1:] *= 2.0
        if n_fft % 2 == 0:
            spec[-1] /= 2.0
        amplitude += spec
    return Spectrum(freq, amplitude / len(segments), segments, band)


def spectral_peaks(spectrum: Spectrum, min_separation_hz: float = 0.0):
    """The dominant peak in the band and the strongest other local maximum at least
    `min_separation_hz` away from it (outside its main lobe and side lobes), each
    (frequency [Hz], amplitude) with the frequency refined by a parabola through three bins."""
    f, amp = spectrum.freq_hz, spectrum.amplitude
    lo, hi = spectrum.band_hz
    inside = np.flatnonzero((f >= lo) & (f <= hi))
    k = inside[(inside > 0) & (inside < len(f) - 1)]
    local = k[(amp[k] >= amp[k - 1]) & (amp[k] > amp[k + 1])]
    if len(local) == 0:  # monotone in the band: the band edge with the larger amplitude
        local = np.array([inside[np.argmax(amp[inside])]])
    order = local[np.argsort(amp[local])[::-1]]
    first = order[0]
    others = [i for i in order[1:] if abs(f[i] - f[first]) >= min_separation_hz]
    df = f[1] - f[0]
    peaks = []
    for i in [first] + others[:1]:
        shift = 0.0
        if 0 < i < len(f) - 1:
            y0, y1, y2 = amp[i - 1], amp[i], amp[i + 1]
            denom = y0 - 2 * y1 + y2
            shift = 0.5 * (y0 - y2) / denom if denom != 0 else 0.0
        peaks.append((float(f[i] + np.clip(shift, -0.5, 0.5) * df), float(amp[i])))
    return peaks


#: a second, faster peak this strong (relative to the dominant one) outside its lobes means two
#: modes; set from the simulated and real flights (single pendulums' strongest other peaks
#: reach 0.10-0.13 of the dominant one, double pendulums' 0.15-0.20)
DOUBLE_PEAK_RATIO = 0.15


def fft_length(swing, velocity_sp, ts: float, vehicle_mass_kg: float, payload_mass_kg: float,
               skip_s: float = 3.0, min_step: float = 0.3) -> LengthEstimate:
    """Cable length from the swing's spectrum (thesis sec. 4.3.2; module docstring): the effective
    length [m] of the dominant peak.

    Parameters
    ----------
    swing : array_like, shape (N,)
        Swing angle [rad] along one axis.
    velocity_sp : array_like, shape (N,)
        Velocity setpoint [m/s] along that axis (its steps start the analysed segments).
    ts : float
        Sample time [s].
    vehicle_mass_kg, payload_mass_kg : float
        Masses [kg] (eq. 4.3).
    skip_s : float
        Seconds skipped after each step [s].
    min_step : float
        Smallest setpoint step [m/s].

    Returns
    -------
    LengthEstimate
    """
    spectrum = swing_spectrum(np.asarray(swing, float), np.asarray(velocity_sp, float), ts,
                              vehicle_mass_kg, payload_mass_kg, skip_s, min_step)
    # a decaying swing over a segment of T seconds has side lobes within about 2.5 / T of its
    # peak: a second mode must lie beyond 3 / T (T the median segment)
    duration = float(np.median([b - a for a, b in spectrum.segments])) * ts
    peaks = spectral_peaks(spectrum, 3.0 / duration)
    freq = peaks[0][0]
    # a second link adds a faster mode; slower content is the vehicle's own motion
    double = len(peaks) > 1 and peaks[1][0] > freq and peaks[1][1] >= DOUBLE_PEAK_RATIO * peaks[0][1]
    return LengthEstimate(
        method="fft", effective_length_m=float(length_from_frequency(freq, vehicle_mass_kg, payload_mass_kg)),
        peaks_hz=[p[0] for p in peaks], double_pendulum_like=bool(double),
        segments=len(spectrum.segments), samples=sum(b - a for a, b in spectrum.segments), spectrum=spectrum,
    )


def differentiator_window(seconds: float, ts: float) -> int:
    """The Savitzky-Golay window [samples, odd, at least 5] spanning about `seconds` [s]."""
    return max(5, int(round(seconds / ts)) // 2 * 2 + 1)


def regression_length(swing, velocity, ts: float, window: int = 21, polyorder: int = 3) -> LengthEstimate:
    """Least squares for l [m] and c in l th'' + c th' + g sin th = -a cos th (module docstring).
    Damping reported as c / l [1/s]; residual as the RMS equation error [m/s^2] and R^2 of the
    fit against g sin th + a cos th.

    Parameters
    ----------
    swing : array_like, shape (N,)
        Swing angle [rad] along one axis.
    velocity : array_like, shape (N,)
        Vehicle velocity [m/s] along that axis.
    ts : float
        Sample time [s].
    window : int
        Savitzky-Golay window [samples, odd].
    polyorder : int
        Savitzky-Golay polynomial order.

    Returns
    -------
    LengthEstimate
    """
    from scipy.signal import savgol_filter

    th = np.asarray(swing, float)
    v = np.asarray(velocity, float)
    if window % 2 == 0 or window <= polyorder + 1:
        raise DataError(f"differentiator window must be odd and longer than {polyorder + 1} samples, got {window}")
    if len(th) < 4 * window:
        raise DataError(f"flight too short for the regression: {len(th)} samples, need {4 * window}")
    if not (np.all(np.isfinite(th)) and np.all(np.isfinite(v))):
        raise DataError("swing or velocity has NaN samples: trim or re-ingest the flight")
    # one smoother for both signals, then the same difference operators: the linear part of
    # the equation holds exactly for the filtered signals (Savitzky-Golay derivatives of
    # different orders have different gains, which would bias l with the window)
    theta = savgol_filter(th, window, polyorder, mode="interp")
    v_f = savgol_filter(v, window, polyorder, mode="interp")
    rate = np.gradient(theta, ts)
    accel = np.gradient(rate, ts)
    pivot = np.gradient(v_f, ts)
    keep = slice(window, len(th) - window)  # the differentiator's edges are poor
    if np.ptp(theta[keep]) < np.radians(0.5):
        raise DataError("the payload barely swings (under 0.5 deg peak to peak): no length to estimate")
    # th'' is the noisiest signal (the swing sensor's noise, twice differentiated), so it is
    # the dependent variable: th'' = -(1/l) (g sin th + a cos th) - (c/l) th'. Noise in the
    # regressand does not bias least squares; as a regressor it would shrink l.
    drive = GRAVITY_THESIS * np.sin(theta[keep]) + pivot[keep] * np.cos(theta[keep])
    # a constant absorbs a swing-angle offset (an attitude estimate tilted by an IMU bias) and
    # the mean wind force; the velocity term the payload's drag relative to the mean wind
    X = np.stack([drive, rate[keep], np.ones_like(drive), v_f[keep]], 1)
    target = accel[keep]
    coef, *_ = np.linalg.lstsq(X, -target, rcond=None)
    inv_length, damping = float(coef[0]), float(coef[1])
    if not inv_length > 0:
        raise DataError(f"the regression gives a non-physical length (1/l = {inv_length:.3g} 1/m): is this the right swing axis?")
    length = 1.0 / inv_length
    # the equation error in the thesis's form: l th'' + c th' + g sin th + a cos th + offset [m/s^2]
    resid = length * (target + X @ coef)
    rhs = -drive
    lhs = length * (target + X[:, 1:] @ coef[1:])
    ss = float(np.sum((rhs - rhs.mean()) ** 2))
    freq = float(np.sqrt(GRAVITY_THESIS / length) / (2 * np.pi))
    return LengthEstimate(
        method="regression", effective_length_m=length, peaks_hz=[freq], damping_per_s=damping,
        residual=float(np.sqrt(np.mean(resid**2))), r_squared=1.0 - float(np.sum(resid**2)) / ss if ss > 0 else None,
        segments=1, samples=int(X.shape[0]),
        fit={"time_index": np.arange(len(th))[keep], "lhs": lhs, "rhs": rhs},
    )


def second_mode(est: LengthEstimate, flight, axis: str, vehicle_mass_kg: float, payload_mass_kg: float | None,
                skip_s: float, min_step: float) -> None:
    """A regression estimate names a double pendulum as the FFT does: where the swing's spectrum after
    the steps (fft_length's test, the band for `payload_mass_kg` or none) shows a second, faster
    mode, `est` gets double_pendulum_like and peaks_hz [its own frequency, the second mode's]."""
    column = f"v{axis}_sp"
    if column not in flight.data:
        return
    try:
        fft = fft_length(flight.column(f"swing_{axis}"), flight.column(column), flight.ts, vehicle_mass_kg,
                         payload_mass_kg or 0.0, skip_s, min_step)
    except DataError:  # no steps to look at: the regression stands alone
        return
    if fft.double_pendulum_like:
        est.double_pendulum_like, est.peaks_hz = True, [est.peaks_hz[0], fft.peaks_hz[1]]


def effective_double_length(m1: float, l1: float, m2: float, l2: float) -> float:
    """Mass-weighted length (m1 l1 + m2 (l1 + l2)) / (m1 + m2) [m] of a two-mass payload."""
    return (m1 * l1 + m2 * (l1 + l2)) / (m1 + m2)


def percent_error(true_m: float, estimate_m: float) -> float:
    """Thesis eq. 7.1: PE = (l_actual - l_estimated) / l_actual * 100 [%]."""
    return (true_m - estimate_m) / true_m * 100.0


def error_words(true_m: float, estimate_m: float) -> str:
    """The error of eq. 7.1 in words: "N % longer than the truth" or "N % shorter than the truth"."""
    pe = percent_error(true_m, estimate_m)
    return f"{abs(pe):.1f} % {'shorter' if pe > 0 else 'longer'} than the truth"


METHODS = ("fft", "regression")
AXES = ("n", "e")


def rigging_offset(effective_length_m: float, known_length_m: float) -> float:
    """The rigging offset [m] (effective pendulum length minus cable length) that a flight with a
    known cable length [m] implies; the cable length of an estimate is its effective length minus it."""
    return effective_length_m - known_length_m


@dataclass
class LengthReport:
    """What `estimate_length` found: the estimate, the rigging offset taken off it, and the
    `payloadctl.length-estimate` document (`to_dict`, docs/formats.md)."""

    estimate: LengthEstimate
    axis: str
    length_offset_m: float
    vehicle_mass_kg: float
    payload_mass_kg: float | None
    settings: dict
    table: dict
    true_length_m: float | None = None
    #: the profile document with the calibrated rigging offset (`known_length_m`), else None
    calibrated_profile: dict | None = field(default=None, repr=False)

    @property
    def cable_length_m(self) -> float:
        """The effective length minus the rigging offset [m]."""
        return self.estimate.effective_length_m - self.length_offset_m

    def to_dict(self) -> dict:
        """The estimate document (schema payloadctl.length-estimate without its header).

        Returns
        -------
        dict
        """
        est, cable = self.estimate, self.cable_length_m
        doc = {
            "cable_length_m": cable, "effective_length_m": est.effective_length_m, "length_offset_m": self.length_offset_m,
            "method": est.method, "axis": self.axis, "peaks_hz": est.peaks_hz,
            "double_pendulum_like": est.double_pendulum_like, "damping_per_s": est.damping_per_s,
            "residual": est.residual, "r_squared": est.r_squared, "segments": est.segments, "samples": est.samples,
            "vehicle_mass_kg": self.vehicle_mass_kg, "payload_mass_kg": self.payload_mass_kg,
            "table": dict(self.table), **self.settings,
        }
        if self.true_length_m is not None:
            doc["true_length_m"] = self.true_length_m
            doc["error_percent"] = percent_error(self.true_length_m, cable)
            doc["error_percent_effective"] = percent_error(self.true_length_m, est.effective_length_m)
        return doc


def estimate_length(flight, profile, method: str = "regression", axis: str = "n", *, payload_mass_kg: float | None = None,
                    skip_s: float = 3.0, min_step: float = 0.3, diff_window_s: float = 1.2,
                    known_length_m: float | None = None, true_length_m: float | None = None,
                    name: str = "flight table") -> LengthReport:
    """Cable length [m] of a flight from its payload swing, less the profile's rigging offset (thesis sec. 4.3.2).

    Parameters
    ----------
    flight : Flight
        The loaded flight: swing_<axis> and v<axis> (regression) or v<axis>_sp (fft).
    profile : Profile
        The vehicle profile: vehicle mass [kg], rigging offset [m].
    method : str
        "fft" (`fft_length`, eq. 4.3) or "regression" (`regression_length`).
    axis : str
        Swing axis: "n" or "e".
    payload_mass_kg : float, optional
        Payload mass [kg]; the fft method needs it.
    skip_s, min_step : float
        fft: seconds skipped after each velocity step [s]; smallest step [m/s].
    diff_window_s : float
        regression: smoother span before differentiating [s].
    known_length_m : float, optional
        A known cable length [m]: calibrate the rigging offset on it (`LengthReport.calibrated_profile`).
    true_length_m : float, optional
        A known cable length [m] to report the error against (eq. 7.1).
    name : str
        How errors and the document name the flight (its path).

    Returns
    -------
    LengthReport
    """
    if method not in METHODS:
        raise SettingError(f"unknown length method {method!r} (choose from {', '.join(METHODS)})", setting="method")
    if axis not in AXES:
        raise SettingError(f"unknown swing axis {axis!r} (choose from {', '.join(AXES)})", setting="axis")
    if method == "fft" and payload_mass_kg is None:
        raise SettingError("the fft method needs the payload mass for eq. 4.3", setting="payload_mass_kg")
    if known_length_m is not None and not known_length_m > 0:
        raise SettingError(f"the known cable length must be positive [m], got {known_length_m}", setting="known_length_m")
    swing_col, vel_col = f"swing_{axis}", f"v{axis}" + ("_sp" if method == "fft" else "")
    purpose = f"the {method} length estimate"
    try:
        flight.require([swing_col, vel_col], purpose)
        swing, velocity = flight.column(swing_col), flight.column(vel_col)
        if method == "fft":
            est = fft_length(swing, velocity, flight.ts, profile.vehicle_mass_kg, payload_mass_kg, skip_s, min_step)
        else:
            est = regression_length(swing, velocity, flight.ts, differentiator_window(diff_window_s, flight.ts))
            second_mode(est, flight, axis, profile.vehicle_mass_kg, payload_mass_kg, skip_s, min_step)
    except DataError as exc:
        raise DataError(exc.message, name) from None
    offset, calibrated = profile.length_offset_m, None
    if known_length_m is not None:
        offset = rigging_offset(est.effective_length_m, known_length_m)
        calibrated = updated_document(profile.document, "rigging", length_offset_m=offset)
    settings = {"skip_seconds": skip_s} if method == "fft" else {"diff_window_s": diff_window_s}
    return LengthReport(est, axis, offset, profile.vehicle_mass_kg, payload_mass_kg, settings,
                        {"path": name, "sha256": flight.meta.get("sha256")}, true_length_m, calibrated)
