"""`payloadctl export-shaper`: an input shaper for the velocity setpoint, tuned to the swing
mode of the vehicle's velocity PID around the pendulum, as a controller file the runner flies;
and the pieces `simulate --compare` shares with it (swing modes from a file, vehicle gains)."""

from __future__ import annotations

from pathlib import Path

import typer

from ..errors import DataError, SettingError

from .errors import UsageError, options
from .app import app
from .common import DEFAULT_PROFILE, JSON_OPTION, emit, input_path, output_option, reads

#: profile section with the vehicle's velocity-loop gains (PX4 names in docs/formats.md)
GAINS_SECTION = "velocity_controller"
GAIN_KEYS = ("p_xy", "i_xy", "d_xy", "veld_lp_hz")


def vehicle_gains(profile, path=None):
    """The velocity PID gains of the profile's [velocity_controller] section (any key left out:
    the Honeybee's, sim.controller.VelocityGains); errors name the profile file `path`."""
    from ..sim.controller import VelocityGains

    section = profile.sections.get(GAINS_SECTION, {})
    if not isinstance(section, dict):
        raise DataError(f"profile key {GAINS_SECTION} must be a table", path)
    values = {}
    for key, value in section.items():
        if key not in GAIN_KEYS:
            raise DataError(f"profile key {GAINS_SECTION}.{key} is unknown (choose from {', '.join(GAIN_KEYS)})", path)
        if isinstance(value, bool) or not isinstance(value, (int, float)) or value < 0:
            raise DataError(f"profile key {GAINS_SECTION}.{key} must be a non-negative number, got {value!r}", path)
        values[key] = float(value)
    return VelocityGains(**values)


def swing_modes_from(path: Path, gains, ts: float) -> tuple[list, dict]:
    """(closed-loop swing modes, provenance) from an MPC controller file (its model, at its ts)
    or a white-box length estimate (the linearised pendulum on a cart at step `ts`), closed with
    the velocity PID `gains` (control.shaper.closed_loop_swing_modes); provenance["ts"] is the
    model's step [s]."""
    from ..control.shaper import closed_loop_swing_modes
    from ..store.atomic import read_json, sha256_file

    doc = read_json(input_path(path))
    provenance = {"source": str(path), "source_sha256": sha256_file(path),
                  "gains": {k: getattr(gains, k) for k in GAIN_KEYS}}
    if doc.get("schema") == "payloadctl.controller":
        from ..linear import expand_model
        from ..store.controller import read_controller

        doc = read_controller(path)
        if doc.get("kind") == "shaper":
            raise DataError("is a shaper file; shapers are tuned from an MPC controller file or a length estimate "
                            "(export-shaper --from, simulate --shaper-from)", str(path))
        A, B, C, _ = expand_model(doc["model"])
        outputs = [s["name"] for s in doc["signals"]["outputs"]]
        inputs = [s["name"] for s in doc["signals"]["inputs"]]
        if "an_sp" not in inputs or "vn" not in outputs:
            raise DataError("the controller's model has no north input an_sp and velocity vn", str(path))
        swing = [i for i, name in enumerate(outputs) if name.startswith("swing") and name.endswith("_n")]
        B, ts = B[:, [inputs.index("an_sp")]], float(doc["ts"])
        provenance["model"] = "controller"
    elif doc.get("schema") == "payloadctl.length-estimate":
        from ..control.mpc import cart_pendulum_model
        from ..store.estimates import read_length_estimate
        from ..whitebox.cart_pendulum import cart_pendulum

        est = read_length_estimate(path)
        length = float(est.get("effective_length_m") or est["cable_length_m"])
        payload = float(est.get("payload_mass_kg") or 0.0)
        try:
            A, B = cart_pendulum(float(est["vehicle_mass_kg"]), payload, length, ts, float(est.get("damping_per_s") or 0.0))
        except DataError as exc:
            raise DataError(exc.message, str(path)) from None
        model = cart_pendulum_model(A, B, ts)
        A, B, C, outputs = model.A, model.B, model.C, model.outputs
        swing = [outputs.index("swing_n")]
        provenance.update(model="whitebox", length_m=length, payload_mass_kg=payload)
    else:
        raise DataError(f"not a controller file or a length estimate (schema {doc.get('schema')!r})", str(path))
    provenance["ts"] = ts
    modes = closed_loop_swing_modes(A, B, C, outputs.index("vn"), swing, ts, gains)
    if not modes:
        raise DataError("the closed loop shows no oscillatory swing mode to shape", str(path))
    if provenance["model"] == "whitebox" and est.get("double_pendulum_like") and len(est.get("peaks_hz") or []) > 1:
        # the single pendulum has one swing mode: a double pendulum's second is the estimate's second peak
        second = float(est["peaks_hz"][1])
        modes.insert(1, {"frequency_hz": second, "damping_ratio": modes[0]["damping_ratio"], "period_s": 1.0 / second,
                         "weight": 0.0, "source": "length estimate's second swing mode"})
    return modes, provenance


def design_shaper(kind: str, modes: list, source: Path):
    from ..control.shaper import design

    try:
        with options({"kind": "--kind"}):
            return design(kind, modes)
    except SettingError:
        raise
    except ValueError as exc:
        raise DataError(str(exc), str(source)) from None


@app.command("export-shaper")
def export_shaper(
    source: Path = reads(typer.Option(..., "--from", help="MPC controller file (export-mpc: its identified model) or length estimate (estimate-length: the white-box pendulum).")),
    output: Path = output_option("Shaper controller file to write (.json)."),
    kind: str = typer.Option("zvd", "--kind", help="zv (two impulses, half a swing period), zvd (three, one period; robust to frequency error) or two-mode (ZVD per swing mode, convolved: a double pendulum)."),
    profile_path: Path = reads(typer.Option(None, "--profile", help="Vehicle profile (TOML): velocity PID gains from [velocity_controller], the shaper tick from ts [s] (default: the Honeybee's).")),
    ts: float | None = typer.Option(None, "--ts", min=0.002, max=0.5, help="Shaper tick [s] (default: the controller file's, else the profile's)."),
    sign_key: Path | None = reads(typer.Option(None, "--sign-key", help="Sign the shaper file with this private key (from `payloadctl keygen`); a vehicle with a trust key then flies it with run-controller --trust-key KEY.pub.", dir_okay=False)),
    as_json: bool = JSON_OPTION,
) -> None:
    """Export an input shaper: a prefilter of the velocity setpoint in front of the vehicle's own velocity loop.

    Tuned to the swing mode of the closed loop it drives (the velocity PID around the
    pendulum, from the controller file's model or the white-box pendulum of a length
    estimate), for vehicles where an MPC is too much. `simulate --controller` flies it.
    """
    from ..control.shaper import shaper_document
    from ..runner import ShaperRunner
    from ..store.controller import write_controller
    from ..store.profile import read_profile

    if ts is not None and not ts > 0:
        raise UsageError(f"--ts must be positive, got {ts}")
    profile_path = profile_path or DEFAULT_PROFILE
    profile = read_profile(profile_path)
    modes, provenance = swing_modes_from(source, vehicle_gains(profile, str(profile_path)), ts or profile.ts)
    tick = ts or provenance["ts"]
    shaper = design_shaper(kind, modes, source)
    from .. import __version__

    provenance["payloadctl_version"] = __version__
    sealed = write_controller(output, shaper_document(shaper, kind, modes[:2] if kind == "two-mode" else modes[:1], tick, provenance),
                              sign_key)
    ShaperRunner(sealed, str(output))  # replays the self-tests, as the vehicle will
    summary = {"output": str(output), "kind": kind, "ts": tick, "times_s": shaper.times_s.tolist(),
               "amplitudes": shaper.amplitudes.tolist(), "duration_s": shaper.duration_s,
               "modes": modes[:2], "checksum": sealed["checksum"]["value"],
               "signed_by": sealed.get("signature", {}).get("key_id")}
    emit(summary, as_json, f"wrote {output}: {kind} shaper, {len(shaper.times_s)} impulses over {shaper.duration_s:.2f} s, "
                           f"tuned to {modes[0]['frequency_hz']:.3f} Hz (damping {modes[0]['damping_ratio']:.3f}); self-tests passed")

