"""Plots of the white-box estimates (matplotlib, Agg backend): mass convergence, swing spectrum, length fit."""

from __future__ import annotations

import numpy as np

from . import png_bytes, pyplot


def mass_convergence_png(estimate, true_mass_kg: float | None = None, thrust_curve_kg: tuple | None = None) -> bytes:
    """The RLS payload-mass estimate [kg] after each sample, against flight time [s]; the range an
    uncalibrated thrust curve allows (f = 0..1) shaded; the axis holds the estimate, the range and the truth."""
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(8, 4))
    t = estimate.time - estimate.time[0]
    ax.plot(t, estimate.history_kg, label="RLS estimate")
    ax.axhline(estimate.payload_mass_kg, color="k", lw=0.8, ls="--", label=f"final {estimate.payload_mass_kg:.3f} kg")
    if thrust_curve_kg is not None:
        ax.axhspan(*thrust_curve_kg, color="0.9", label=f"thrust curve f = 0..1: {thrust_curve_kg[0]:.3f}..{thrust_curve_kg[1]:.3f} kg")
    if true_mass_kg is not None:
        ax.axhline(true_mass_kg, color="g", lw=0.8, label=f"truth {true_mass_kg:.3f} kg")
    ax.set_ylim(*mass_axis_limits(estimate.payload_mass_kg, estimate.std_kg, true_mass_kg, thrust_curve_kg))
    ax.set_xlabel("time since first sample used [s]")
    ax.set_ylabel("payload mass [kg]")
    ax.legend()
    ax.grid(alpha=0.3)
    fig.tight_layout()
    return png_bytes(fig)


def mass_axis_limits(final_kg: float, std_kg: float, true_mass_kg: float | None = None,
                     thrust_curve_kg: tuple | None = None) -> tuple[float, float]:
    """The mass plot's y range [kg]: the estimate, the thrust-curve range and the truth inside it,
    with a margin of 4 std (at least 0.05 kg) or a tenth of their span."""
    shown = [final_kg] + list(thrust_curve_kg or ()) + ([] if true_mass_kg is None else [true_mass_kg])
    low, high = min(shown), max(shown)
    margin = max(0.1 * (high - low), 4 * std_kg, 0.05)
    return low - margin, high + margin


def length_png(estimate, ts: float) -> bytes:
    """FFT: the swing spectrum with the search band and peaks; regression: both sides of the equation."""
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(8, 4))
    if estimate.spectrum is not None:
        s = estimate.spectrum
        top = min(len(s.freq_hz), int(np.searchsorted(s.freq_hz, 2 * s.band_hz[1])))
        ax.plot(s.freq_hz[:top], np.degrees(s.amplitude[:top]))
        ax.axvspan(*s.band_hz, color="0.9", label="searched (3 m .. 0.2 m pendulum)")
        for f in estimate.peaks_hz:
            ax.axvline(f, color="r", lw=0.8, ls="--")
        ax.set_xlabel("frequency [Hz]")
        ax.set_ylabel("single-sided amplitude [deg]")
        ax.set_title(f"FFT: peaks {', '.join(f'{f:.3f}' for f in estimate.peaks_hz)} Hz, "
                     f"effective length {estimate.effective_length_m:.3f} m")
        ax.legend()
    else:
        t = estimate.fit["time_index"] * ts
        ax.plot(t, estimate.fit["rhs"], lw=0.8, label="-a cos(th) - g sin(th)")
        ax.plot(t, estimate.fit["lhs"], lw=0.8, label="l th'' + c th' + offset + drag (fitted)")
        ax.set_xlabel("time [s]")
        ax.set_ylabel("[m/s^2]")
        ax.set_title(f"regression: effective length {estimate.effective_length_m:.3f} m, R^2 {estimate.r_squared:.3f}")
        ax.legend()
    ax.grid(alpha=0.3)
    fig.tight_layout()
    return png_bytes(fig)


def swing_png(time, estimate, measured, ts: float) -> bytes:
    """Estimated (and measured) swing angles [deg] against time, per axis."""
    plt = pyplot()
    fig, axes = plt.subplots(2, 1, figsize=(10, 5), sharex=True)
    t = time - time[0]
    for i, (ax, name) in enumerate(zip(axes, ("swing_n", "swing_e"))):
        if measured is not None:
            ax.plot(t, np.degrees(measured[:, i] - measured[:, i].mean()), color="0.5", lw=0.8, label="measured")
        ax.plot(t, np.degrees(estimate[:, i]), lw=0.8, label="estimate")
        ax.set_ylabel(f"{name} [deg]")
        ax.grid(alpha=0.3)
        ax.legend(loc="upper right")
    axes[-1].set_xlabel("time [s]")
    fig.tight_layout()
    return png_bytes(fig)
