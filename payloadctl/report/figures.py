"""The report's figures: pure functions of arrays returning inline SVG text (matplotlib, Agg).

Deterministic: no date in the SVG, a fixed id salt, text kept as text (no embedded fonts)."""

from __future__ import annotations

import io

import numpy as np

from ..plotting import pyplot

#: most points drawn per line: the page stays small (a 200 s flight at 30 ms is 6,700 samples)
MAX_POINTS = 1500


def svg_text(fig) -> str:
    """`fig` as standalone SVG text (no XML prolog, no date, stable ids), then closed."""
    plt = pyplot()
    with plt.rc_context({"svg.hashsalt": "payloadctl", "svg.fonttype": "none"}):
        buf = io.StringIO()
        fig.savefig(buf, format="svg", metadata={"Date": None, "Creator": None})
    plt.close(fig)
    text = buf.getvalue()
    return text[text.index("<svg"):]


def _thin(*arrays):
    """Every k-th sample so that at most MAX_POINTS remain (the same k for all arrays)."""
    n = len(arrays[0])
    k = max(1, int(np.ceil(n / MAX_POINTS)))
    return [np.asarray(a)[::k] for a in arrays]


def _figure(rows: int = 1, height: float = 2.6, sharex: bool = True):
    plt = pyplot()
    fig, axes = plt.subplots(rows, 1, figsize=(7.5, height * rows), sharex=sharex, squeeze=False)
    return fig, axes[:, 0]


def _finish(fig, axes) -> str:
    for ax in axes:
        ax.grid(alpha=0.3)
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize=8, loc="upper right")
    fig.tight_layout()
    return svg_text(fig)


def trajectory(north_m: np.ndarray, east_m: np.ndarray) -> str:
    """Ground track [m]: north against east, integrated from the logged velocity."""
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(7.5, 3.6))
    e, n = _thin(east_m, north_m)
    ax.plot(e, n, lw=1.0)
    ax.plot(e[:1], n[:1], "o", color="g", label="start")
    ax.plot(e[-1:], n[-1:], "s", color="r", label="end")
    ax.set(xlabel="east [m]", ylabel="north [m]", title="trajectory (integrated velocity)")
    ax.set_aspect("equal", adjustable="datalim")
    return _finish(fig, [ax])


def velocity_tracking(time_s, velocity: dict, setpoint: dict) -> str:
    """Velocity against its setpoint [m/s] per horizontal axis ({axis name: array})."""
    fig, axes = _figure(len(velocity))
    for ax, name in zip(axes, velocity):
        t, v, sp = _thin(time_s, velocity[name], setpoint[name])
        ax.plot(t, sp, color="0.4", lw=0.9, ls="--", label="setpoint")
        ax.plot(t, v, lw=0.9, label="measured")
        ax.set_ylabel(f"{name} [m/s]")
    axes[-1].set_xlabel("time [s]")
    return _finish(fig, axes)


def hover_thrust(time_s, thrust, reference: float | None) -> str:
    """PX4's hover-thrust estimate [1] over the flight, with the no-load reference."""
    fig, axes = _figure(1)
    t, h = _thin(time_s, thrust)
    axes[0].plot(t, h, lw=0.9, label="hover thrust (with payload)")
    if reference is not None:
        axes[0].axhline(reference, color="k", lw=0.8, ls="--", label=f"no-load reference {reference:.3f}")
    axes[0].set(xlabel="time [s]", ylabel="normalised thrust [1]")
    return _finish(fig, axes)


def swing_angles(time_s, measured: dict, estimated: dict) -> str:
    """Swing angles [deg] against time: measured and, where there is attitude, the estimate."""
    names = list(dict.fromkeys([*measured, *estimated]))
    fig, axes = _figure(len(names))
    for ax, name in zip(axes, names):
        if name in measured:
            t, m = _thin(time_s, measured[name])
            ax.plot(t, np.degrees(m), color="0.45", lw=0.8, label="measured")
        if name in estimated:
            t, e = _thin(time_s, estimated[name])
            ax.plot(t, np.degrees(e), lw=0.8, label="estimated from attitude")
        ax.set_ylabel(f"{name} [deg]")
    axes[-1].set_xlabel("time [s]")
    return _finish(fig, axes)


def length_regression(time_s, rhs, lhs, length_m: float, r_squared: float) -> str:
    """Both sides of the pendulum regression l th'' + c th' + g sin th = -a cos th [m/s^2]."""
    fig, axes = _figure(1, 3.0)
    t, r, l = _thin(time_s, rhs, lhs)
    axes[0].plot(t, r, lw=0.8, color="0.45", label="-a cos(th) - g sin(th)")
    axes[0].plot(t, l, lw=0.8, label="l th'' + c th' (fitted)")
    axes[0].set(xlabel="time [s]", ylabel="[m/s^2]", title=f"effective length {length_m:.3f} m, R^2 {r_squared:.3f}")
    return _finish(fig, axes)


def search_landscape(delays, ranks, nmae, chosen: tuple[int, int] | None, label: str) -> str:
    """Best NMAE over training lengths for each (delays q, rank p), log colour scale; the pick marked."""
    plt = pyplot()
    from matplotlib.colors import LogNorm

    q_values, p_values = np.unique(delays), np.unique(ranks)
    grid = np.full((len(p_values), len(q_values)), np.nan)
    qi, pi = np.searchsorted(q_values, delays), np.searchsorted(p_values, ranks)
    for a, b, v in zip(pi, qi, nmae):
        if np.isfinite(v) and not v >= grid[a, b]:
            grid[a, b] = v
    fig, ax = plt.subplots(figsize=(7.5, 4.2))
    finite = grid[np.isfinite(grid)]
    norm = LogNorm(vmin=max(finite.min(), 1e-4), vmax=max(finite.max(), finite.min() * 1.01)) if finite.size else None
    mesh = ax.pcolormesh(q_values, p_values, grid, shading="nearest", cmap="viridis_r", norm=norm, rasterized=True)
    fig.colorbar(mesh, ax=ax, label=label)
    if chosen is not None:
        ax.plot([chosen[0]], [chosen[1]], marker="*", color="r", markersize=14, label="pick")
    ax.set(xlabel="delays q [samples]", ylabel="rank p", title="search landscape (best over training lengths)")
    return _finish(fig, [ax])


def rollouts(time_s, measured, predicted: dict, outputs: list[str]) -> str:
    """Test-window rollouts: measured against each model's prediction, per output.
    `measured` (runs, R, ny); `predicted` {label: (runs, R, ny)}; `time_s` (runs, R)."""
    fig, axes = _figure(len(outputs), sharex=True)
    runs = measured.shape[0]
    for j, (ax, name) in enumerate(zip(axes, outputs)):
        scale = np.degrees(1.0) if name.startswith("swing") else 1.0
        for r in range(runs):
            first = r == 0
            ax.plot(time_s[r], measured[r, :, j] * scale, color="0.3", lw=1.0, label="measured" if first else None)
            for k, (label, p) in enumerate(predicted.items()):
                ax.plot(time_s[r], p[r, :, j] * scale, lw=0.8, ls="-" if k == 0 else ":", color=f"C{k}",
                        label=label if first else None)
        ax.set_ylabel(f"{name} [{'deg' if scale != 1.0 else 'm/s'}]")
    axes[-1].set_xlabel("time [s]")
    return _finish(fig, axes)


def swing_modes(modes: dict) -> str:
    """Swing modes in the s-plane: damped frequency [Hz] against decay rate [1/s], per source
    ({label: [{frequency_hz, damping_ratio}, ...]})."""
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(7.5, 3.2))
    for k, (label, found) in enumerate(modes.items()):
        f = np.array([m["frequency_hz"] for m in found])
        z = np.array([m["damping_ratio"] for m in found])
        wn = 2 * np.pi * f / np.sqrt(np.clip(1 - z ** 2, 1e-12, None))
        ax.plot(-z * wn, f, "o" if k == 0 else "x", markersize=9, color=f"C{k}", label=label)
    ax.axvline(0.0, color="k", lw=0.6)
    ax.set(xlabel="real part of s [1/s]", ylabel="damped frequency [Hz]", title="swing modes")
    return _finish(fig, [ax])


def closed_loop(time_s, velocity, reference, swing, title: str) -> str:
    """A simulated closed-loop flight: velocity against reference [m/s] and swing [deg]."""
    fig, axes = _figure(2, 2.3)
    t, v, r, s = _thin(time_s, velocity, reference, swing)
    axes[0].plot(t, r, color="0.4", ls="--", lw=0.9, label="reference")
    axes[0].plot(t, v, lw=0.9, label="velocity")
    axes[0].set(ylabel="vn [m/s]", title=title)
    axes[1].plot(t, np.degrees(s), lw=0.9, color="C3")
    axes[1].set(ylabel="swing_n [deg]", xlabel="time [s]")
    return _finish(fig, axes)


def reference_accel_curve(points: list[dict], thresholds: dict) -> str:
    """Swing RMS against rise time, both as ratios to PID's on one step schedule: the MPC at each
    --reference-accel A [m/s^2] (a line, labelled with A), the ZV and ZVD shapers, PID at (1, 1),
    and the verdict's limits dashed (report.content.reference_accel_curve's points)."""
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(7.5, 3.8))
    drawn = [p for p in points if p["swing_rms_ratio"] is not None and p["rise_ratio"] is not None]
    mpc = [p for p in drawn if p["controller"] == "mpc"]
    ax.plot([p["rise_ratio"] for p in mpc], [p["swing_rms_ratio"] for p in mpc], "o-", color="C0", label="MPC (--reference-accel A)")
    for p in mpc:
        ax.annotate(f"A = {p['reference_accel_mps2']:g}", (p["rise_ratio"], p["swing_rms_ratio"]), textcoords="offset points",
                    xytext=(4, -12), fontsize=8)
    for k, p in enumerate(q for q in drawn if q["controller"] != "mpc"):
        ax.plot([p["rise_ratio"]], [p["swing_rms_ratio"]], "sD"[k % 2], markersize=8, color=f"C{k + 1}", label=p["controller"].upper())
    ax.plot([1.0], [1.0], "x", markersize=9, color="k", label="PID")
    ax.axhline(thresholds["swing_rms_ratio_max"], color="0.5", lw=0.8, ls="--")
    ax.axvline(thresholds["rise_ratio_max"], color="0.5", lw=0.8, ls="--")
    ax.set(xlabel="rise time / PID's [1]", ylabel="swing RMS / PID's [1]", title="swing against rise (velocity steps)")
    ax.set_ylim(bottom=0)
    return _finish(fig, [ax])
