"""`payloadctl export-mpc` (model or white-box estimates -> controller file) and
`payloadctl run-controller` (the onboard runner behind a MAVLink link to PX4)."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import typer

from ..control.offboard import STALE_AFTER_S
from ..errors import DataError

from .errors import UsageError, options
from .app import app
from .common import DEFAULT_PROFILE, JSON_OPTION, emit, info, input_path, output_option, reads, warn, writes

TRUST_KEY_OPTION = reads(typer.Option(None, "--trust-key", help="Accept only a controller file signed by this public key (.pub from `payloadctl keygen`); an unsigned or otherwise signed file is refused (exit 3). Needs the cryptography package.", dir_okay=False))
WEIGHT_KEYS = ("velocity", "swing", "swing_rate", "input", "input_rate", "slack_quadratic", "slack_linear")


#: the largest cost weight (beyond it the QP's conditioning, not the weight, decides the answer)
MAX_WEIGHT = 1e6


def parse_weights(text: str | None) -> dict:
    """'swing=10,input_rate=2' -> {'swing': 10.0, 'input_rate': 2.0}."""
    if not text:
        return {}
    out = {}
    for item in text.split(","):
        key, _, value = item.partition("=")
        key = key.strip()
        if key not in WEIGHT_KEYS:
            raise UsageError(f"--weights: unknown weight {key!r} (choose from {', '.join(WEIGHT_KEYS)})")
        try:
            out[key] = float(value)
        except ValueError:
            raise UsageError(f"--weights: {key} needs a number, got {value!r}") from None
        if not (math.isfinite(out[key]) and 0 <= out[key] <= MAX_WEIGHT):
            raise UsageError(f"--weights: {key} must be in [0, {MAX_WEIGHT:g}], got {value.strip()}")
    return out


def _sha(path: Path) -> str:
    from ..store.atomic import sha256_file

    return sha256_file(path)


def _whitebox(mass_path: Path | None, length_path: Path | None, ts: float):
    from ..control.export import whitebox_model
    from ..store.estimates import read_length_estimate, read_mass_estimate

    if mass_path is None or length_path is None:
        raise UsageError("--whitebox and the white-box fallback need both --mass-estimate and --length-estimate")
    mass = read_mass_estimate(input_path(mass_path))
    length = read_length_estimate(input_path(length_path))
    files = {"mass_estimate": str(mass_path), "mass_estimate_sha256": _sha(mass_path),
             "length_estimate": str(length_path), "length_estimate_sha256": _sha(length_path)}
    try:
        return whitebox_model(mass, length, ts, files)
    except DataError as exc:
        raise DataError(exc.message, str(length_path)) from None


@app.command("export-mpc")
def export_mpc(
    model: Path | None = reads(typer.Argument(None, help="Model file from fit-dmdc, fit-havok or search (omit with --whitebox).")),
    output: Path = output_option("Controller file to write (.json)."),
    horizon: int | None = typer.Option(None, "--horizon", "-N", min=2, max=400, help="Prediction horizon [steps of ts]; default: one period of the identified swing mode."),
    weights: str | None = typer.Option(None, "--weights", help="Cost weights per step, e.g. swing=10,input_rate=2: velocity [1/(m/s)^2] (default 3), swing [1/rad^2] (1), swing_rate [1/(rad/s)^2] (default 100/omega^2 from the identified swing mode omega [rad/s]), input (0.3) and input_rate (2) [1/(m/s^2)^2], slack_quadratic [1/rad^2] (2e3), slack_linear [1/rad] (20)."),
    accel_limit: float = typer.Option(3.0, "--accel-limit", help="Horizontal acceleration bound [m/s^2], symmetric, on the command with u_bar added back."),
    rate_limit: float = typer.Option(20.0, "--rate-limit", help="Bound on the command's rate of change [m/s^3]."),
    swing_limit: str = typer.Option("auto", "--swing-limit", help="Soft bound on every swing angle [deg] (slack with a quadratic penalty), 'none', or 'auto': twice the reference ramp's steady lean, 2 atan(a/g), at least 10.5 deg."),
    stabilise: bool = typer.Option(False, "--stabilise", help="Project model eigenvalues outside the unit circle onto it instead of refusing the model (a changed model, said in the summary: fly it on the simulator first; the remedy for an unstable model is the white-box fallback, --mass-estimate and --length-estimate)."),
    stability_tolerance: float = typer.Option(1e-3, "--stability-tolerance", help="Spectral radius allowed above 1 before a model counts as unstable [1]."),
    disturbance: float = typer.Option(0.03, "--disturbance-std", min=0.0, max=1.0, help="Estimator: input-disturbance random walk [m/s^2 per step] for offset-free tracking (drag, wind, IMU offset); 0 turns it off."),
    control_model: str = typer.Option("structured", "--control-model", help="What the MPC predicts with, from a MODEL file: structured (a pendulum with thrust lag on both horizontal axes, fitted to the identified model's swing mode and pulse responses; default) or identified (the delay-embedded model itself, its own axes only)."),
    reference_accel: str = typer.Option("0.8", "--reference-accel", help="The knob on the swing-vs-rise curve [m/s^2]: the MPC tracks a ramp of this acceleration toward each new velocity reference (steady lean about atan(a/g)), damping the swing by feedback; lower: less swing, slower rise. 'none' tracks the step itself."),
    whitebox: bool = typer.Option(False, "--whitebox", help="Build the linearised pendulum on a cart from white-box estimates (thesis Table 7.1) and add its LQR gain."),
    mass_estimate: Path | None = reads(typer.Option(None, "--mass-estimate", help="Mass estimate from estimate-mass: with --whitebox the model, with a MODEL file the fallback (with --length-estimate) where the identified model gives no acceptable controller.")),
    length_estimate: Path | None = reads(typer.Option(None, "--length-estimate", help="Length estimate from estimate-length: with --whitebox the model, with a MODEL file the white-box fallback.")),
    ts: float = typer.Option(0.03, "--ts", min=0.002, max=0.5, help="With --whitebox: controller sample time [s] (the fallback takes the model's)."),
    swing_estimator: Path | None = reads(typer.Option(None, "--swing-estimator", help="A table written by `estimate-swing --replace` (the model learnt the estimated swing): the runner then estimates swing_n/swing_e each tick from velocity and attitude with that table's estimator (swing_source \"estimate\").", dir_okay=False)),
    codegen: Path | None = writes(typer.Option(None, "--codegen", help="Also write OSQP's generated C solver, a tiny C runner and build.sh (gcc) into this folder; its tick applies the vehicle's limits (--profile) and the Python runner's plausibility checks."), folder=True),
    profile_path: Path | None = reads(typer.Option(None, "--profile", help="With --codegen: the vehicle profile (TOML) whose [limits] the C runner bakes in, as run-controller applies them (default: the Honeybee's; left out there: PX4's MPC_XY_VEL_MAX 12 m/s, MPC_ACC_HOR_MAX 5 m/s^2, jerk 500 m/s^3): a reference beyond speed_mps [m/s] is refused, the acceleration setpoint is clipped to accel_mps2 [m/s^2] and its rate to jerk_mps3 [m/s^3], whatever the controller file allows.", dir_okay=False)),
    sign_key: Path | None = reads(typer.Option(None, "--sign-key", help="Sign the controller file with this private key (from `payloadctl keygen`); the vehicle then loads it with --trust-key KEY.pub.", dir_okay=False)),
    as_json: bool = JSON_OPTION,
) -> None:
    """Export a swing-damping linear MPC (condensed QP, OSQP) as a controller file for the onboard runner.

    By default the MPC predicts with a structured model (a pendulum under a thrust lag on both
    horizontal axes) fitted to the identified model, so a north-only model also holds east
    velocity. It tracks a ramp toward each velocity reference (--reference-accel) while
    penalising swing, input and input rate, with input and rate bounds and a soft swing bound;
    a Riccati terminal cost; a steady-state Kalman filter (with an input disturbance)
    estimates the model state from measurements.
    The file is checksummed and carries self-tests that the runner replays on load.

    From a search's model file the controller is built on its single best validated model (the
    file's control section), not the ensemble the search reports for prediction. A model that
    gives no acceptable controller (unstable, no pendulum fits it, or its structured pendulum is
    off its own dominant swing mode by more than 5% in frequency or damped 0.2 or more) is refused,
    or, given --mass-estimate and --length-estimate, replaced by the white-box MPC from the
    flight's own estimates; the summary and the file's provenance.built_on say which and why.
    """
    from ..control.export import NO_CONTROLLER, design_controller, swing_source
    from ..numerics import single_threaded_blas
    from ..runner import Runner
    from ..store.controller import write_controller

    if whitebox == (model is not None):
        raise UsageError("give a MODEL file or --whitebox (with --mass-estimate and --length-estimate), not both")
    if not (0 < accel_limit <= 15 and 0 < rate_limit <= 500):
        raise UsageError("--accel-limit must be in (0, 15] m/s^2 and --rate-limit in (0, 500] m/s^3")
    text = swing_limit.strip().lower()
    limit = None if text == "none" else "auto" if text == "auto" else _float(swing_limit, "--swing-limit")
    if isinstance(limit, float) and not 0 < limit <= 60:
        raise UsageError("--swing-limit must be in (0, 60] deg, 'none' or 'auto'")
    if disturbance < 0 or stability_tolerance < 0:
        raise UsageError("--disturbance-std and --stability-tolerance must be non-negative")
    ramp = None if reference_accel.strip().lower() == "none" else _float(reference_accel, "--reference-accel")
    if ramp is not None and not 0 < ramp <= 15:
        raise UsageError("--reference-accel must be in (0, 15] m/s^2 or 'none'")
    if profile_path is not None and codegen is None:
        raise UsageError("--profile gives the C runner's vehicle limits: it needs --codegen (run-controller takes its own --profile)")
    limits = None
    if codegen is not None:
        from ..store.profile import read_profile

        limits = read_profile(input_path(profile_path or DEFAULT_PROFILE)).limits
    source = str(model) if model is not None else str(length_estimate)
    estimator = None
    if swing_estimator is not None:
        from ..store.flight import read_flight

        estimator = read_flight(input_path(swing_estimator)).meta.get("swing_estimator") or {}
        try:
            swing_source(estimator)
        except DataError as exc:
            raise DataError(exc.message, str(swing_estimator)) from None
    with single_threaded_blas():
        fallback = reason = no_fallback = None
        if whitebox:
            identified = _whitebox(mass_estimate, length_estimate, ts)
        else:
            from ..store.model import read_control_model

            identified, section = read_control_model(input_path(model))
            reason = (f"the single best validated model (q = {identified.delays}, p = {identified.rank}) in the model "
                      "file's control section" if section else f"the model file's single model (q = {identified.delays}, "
                      f"p = {identified.rank})")
            if mass_estimate is not None or length_estimate is not None:
                try:
                    fallback = _whitebox(mass_estimate, length_estimate, identified.ts)
                except DataError as exc:  # said only if the identified model gives no controller either
                    no_fallback = f"{exc.path}: {exc.message}" if exc.path else exc.message
        try:
            with options({"control_model": "--control-model"}):
                design = design_controller(
                    identified, control_model=control_model, horizon=horizon, weights=parse_weights(weights),
                    accel_limit=accel_limit, rate_limit=rate_limit, swing_limit_deg=limit, stabilise=stabilise,
                    stability_tolerance=stability_tolerance, disturbance_std=disturbance, reference_accel=ramp,
                    swing_estimator=estimator, fallback=fallback, reason=reason,
                    provenance=None if whitebox else {"model_file": str(model), "model_sha256": _sha(model)})
        except NO_CONTROLLER as exc:
            remedy = (f"and the white-box fallback is not possible either ({no_fallback})" if no_fallback else
                      "give --mass-estimate and --length-estimate (estimate-mass, estimate-length) to fall back to "
                      "the white-box MPC")
            raise DataError(f"no controller from this model: {exc.message}; {remedy}", source) from None
        except DataError as exc:
            raise DataError(exc.message, exc.path or source) from None
        doc, cm = design.document, design.model
        for text in design.warnings:
            warn(f"{source}: {text}")
        if codegen is not None and doc["swing_source"] == "estimate":
            warn(f"{codegen}: the C runner has no swing estimator: its caller supplies swing_n, swing_e "
                 "(the Python runner estimates them from velocity and attitude)")
        sealed = write_controller(output, doc, sign_key)
        runner = Runner(sealed, str(output), limits=limits)  # replays the self-tests, as the vehicle will
        written = [str(output)]
        build = None
        if codegen is not None:
            from ..store import codegen as cg

            build = " ".join(cg.emit(runner, codegen))
            written.append(str(codegen))
    mode = doc["swing_mode"] or {}
    summary = {
        "output": str(output), "files": written, "method": cm.provenance.get("method"),
        "control_model": "whitebox" if whitebox else control_model, "structured_fit": cm.provenance.get("structured_fit"),
        "inputs": cm.inputs, "reference_accel_mps2": ramp,
        "horizon": doc["horizon"], "horizon_s": doc["horizon"] * cm.ts, "ts": cm.ts,
        "swing_period_s": mode.get("period_s"), "swing_frequency_hz": mode.get("frequency_hz"),
        "states": int(runner.A.shape[0]), "qp_variables": int(runner.qp.hessian.shape[0]),
        "qp_constraints": int(runner.qp.A.shape[0]), "spectral_radius": float(cm.eigenvalue_magnitudes[0]),
        "u_bar": doc["u_bar"], "bounds": doc["bounds"], "weights": doc["weights"],
        "checksum": sealed["checksum"]["value"], "self_tests": len(doc["self_tests"]),
        "signed_by": sealed.get("signature", {}).get("key_id"),
        "lqr_gain": doc.get("lqr", {}).get("gain"), "build": build, "warnings": design.warnings,
        "swing_source": doc["swing_source"], "built_on": design.built_on,
        "codegen_vehicle_limits": None if limits is None else dataclasses.asdict(limits),
    }
    human = (f"wrote {output}: built on the {design.built_on['model']} model ({design.built_on['reason']}), horizon {doc['horizon']} steps ({doc['horizon'] * cm.ts:.2f} s), "
             f"{summary['states']} states, {summary['qp_variables']} QP variables, self-tests passed")
    if build:
        human += (f"\nC runner in {codegen} (vehicle limits {limits.speed_mps:g} m/s, {limits.accel_mps2:g} m/s^2, "
                  f"{limits.jerk_mps3:g} m/s^3): build with `sh {codegen}/build.sh`")
    emit(summary, as_json, human)


def _float(text: str, option: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise UsageError(f"{option} needs a number, got {text!r}") from None
    if not math.isfinite(value):
        raise UsageError(f"{option} must be finite")
    return value


@app.command("run-controller")
def run_controller(
    controller: Path | None = reads(typer.Argument(None, help="Controller file from export-mpc, or a shaper file from export-shaper (then the shaped velocity setpoints are sent); none with --identify-in-flight.")),
    connect: str = typer.Option("udp:127.0.0.1:14540", "--connect", help="MAVLink connection of the PX4 offboard link: udp://[HOST]:PORT or udpin://HOST:PORT listens, udpout://HOST:PORT sends, tcp://HOST:PORT, serial:///dev/ttyUSB0:BAUD [bit/s], or pymavlink's udp:HOST:PORT (listens), udpout:, tcp:, /dev/ttyACM0."),
    reference: str = typer.Option("0,0", "--reference", help="Velocity reference vn,ve [m/s] when PX4 sends no NAMED_VALUE_FLOAT vn_sp/ve_sp."),
    duration: float | None = typer.Option(None, "--duration", help="Stop after this many seconds [s] (default: run until a safety stop)."),
    stale_after: float = typer.Option(STALE_AFTER_S, "--stale-after", help="A measurement older than this stops commanding [s] (a quarter of PX4's 1 s offboard-loss timeout)."),
    prestream: float = typer.Option(1.0, "--prestream", help="Seconds of setpoint streaming before offboard mode is requested [s]."),
    no_offboard: bool = typer.Option(False, "--no-offboard", help="Stream setpoints but never request offboard mode."),
    connect_timeout: float = typer.Option(10.0, "--connect-timeout", help="Give up when no heartbeat and measurements arrive within this [s]."),
    trust_key: Path | None = TRUST_KEY_OPTION,
    late_after: float | None = typer.Option(None, "--late-after", help="Deadline slack [s]: a tick starting this late or taking this long stops commanding (default: one controller period)."),
    speed_up: float = typer.Option(1.0, "--speed-up", help="The vehicle's clock runs this many times faster than real time [1]: a simulated vehicle (simulate --mavlink --speed-up); every other time option is in vehicle seconds."),
    profile_path: Path | None = reads(typer.Option(None, "--profile", help="Vehicle profile (TOML): the vehicle's limits from [limits] (default: the Honeybee's; left out there: PX4's MPC_XY_VEL_MAX 12 m/s, MPC_ACC_HOR_MAX 5 m/s^2). They bound what is sent whatever the controller file says.", dir_okay=False)),
    max_speed: float | None = typer.Option(None, "--max-speed", help="The vehicle's speed limit [m/s] per horizontal axis (overrides the profile's limits.speed_mps): a larger --reference or link vn_sp/ve_sp is refused, shaped velocity setpoints are clipped to it."),
    max_accel: float | None = typer.Option(None, "--max-accel", help="The vehicle's acceleration limit [m/s^2] (overrides limits.accel_mps2): acceleration setpoints and the rate of shaped velocity setpoints are clipped to it."),
    max_jerk: float | None = typer.Option(None, "--max-jerk", help="The vehicle's limit on the acceleration setpoint's rate [m/s^3] (overrides limits.jerk_mps3)."),
    target_system: int | None = typer.Option(None, "--target-system", min=1, max=255, help="Listen only to the autopilot of this MAVLink system id [1..255] (default: the first autopilot HEARTBEAT's); other senders are ignored and counted in the summary."),
    identify_in_flight: bool = typer.Option(False, "--identify-in-flight", help="No controller file: listen while the vehicle's own PID flies (no setpoints, no mode request), record LOCAL_POSITION_NED vn, ve, vd, NAMED_VALUE_FLOAT swing_n (swing_e, vn_sp, ve_sp where sent) and POSITION_TARGET_LOCAL_NED afx, afy (the acceleration setpoint flown) every ts of --profile; identify (DMDc search, controller design, guard) every --identify-every s from 15 s on in a worker process; request OFFBOARD and fly the MPC only when a controller passed every check, the swing is below --engage-below and vn_sp/ve_sp did not change for 3 s; hand back to the PID (setpoints stop, POSCTL requested) when the swing passes --disengage-above, a tick fails or comes late, or the vehicle does not enter or leaves OFFBOARD; then identify afresh. Needs only the vehicle profile."),
    engage_below: float | None = typer.Option(None, "--engage-below", min=0.1, max=45.0, help="With --identify-in-flight: engage only while the swing (its largest over the last swing period) is below this [deg] (default: half the controller's soft swing bound)."),
    disengage_above: float | None = typer.Option(None, "--disengage-above", min=0.1, max=89.0, help="With --identify-in-flight: hand back to the PID when the swing exceeds this [deg] (default: twice the controller's soft swing bound)."),
    identify_every: float = typer.Option(5.0, "--identify-every", min=1.0, max=120.0, help="With --identify-in-flight: seconds between identifications while the PID flies [vehicle s] (the first after 15 s)."),
    probe_every: float | None = typer.Option(None, "--probe-every", min=10.0, max=600.0, help="With --identify-in-flight: while the MPC flies, start a 10 s probe every this many seconds [vehicle s] (a +-0.3 m/s^2 dither on its north command, the probe's data identified by the recursive fit in the worker) and swap in a controller whose swing mode moved more than 10 % (a payload picked up or dropped, a cable length change); the dither costs swing (default: no probes, as simulate --probe-every)."),
    inflight_log: Path | None = writes(typer.Option(None, "--log", help="With --identify-in-flight: write every identification, decision and mode change here, one JSON object a line (simulate --log's format; t_s from the first measurement [vehicle s], wall_s from request to result).", dir_okay=False)),
    as_json: bool = JSON_OPTION,
) -> None:
    """Run the controller onboard: PX4 measurements in, SET_POSITION_TARGET_LOCAL_NED acceleration setpoints out.

    type_mask 3135: position, velocity, yaw and yaw rate ignored; afx, afy from the MPC, afz
    holds zero vertical speed. A north-only controller sends type_mask 3247 instead: east as
    the reference velocity vy (the vehicle's velocity loop holds it), afy ignored. A shaper
    file sends type_mask 3527: the shaped velocity references vx, vy and vz = 0 (the vehicle's
    velocity loop flies them), accelerations ignored. On a stale
    measurement, a missed deadline or a failed solve it stops commanding (exit 3) so PX4's
    offboard-loss failsafe takes over.
    """
    from ..control.offboard import LinkSettings, OffboardLink
    from ..runner import Runner
    from ..store.profile import read_profile

    ref = [_float(v, "--reference") for v in reference.split(",")]
    if not 1 <= len(ref) <= 2:
        raise UsageError("--reference takes vn or vn,ve")
    profile = read_profile(input_path(profile_path or DEFAULT_PROFILE))
    try:
        limits = profile.limits.overridden(speed_mps=max_speed, accel_mps2=max_accel, jerk_mps3=max_jerk)
    except ValueError as exc:
        raise UsageError(f"--max-speed, --max-accel, --max-jerk: {exc}") from None
    for name, value in zip(("vn", "ve"), ref):
        if abs(value) > limits.speed_mps:
            raise UsageError(f"--reference {name} = {value:g} m/s is beyond the vehicle's speed limit {limits.speed_mps:g} m/s "
                             "(--max-speed, or limits.speed_mps in --profile)")
    if not (stale_after > 0 and prestream >= 0 and connect_timeout > 0) or (duration is not None and duration <= 0):
        raise UsageError("--stale-after, --connect-timeout and --duration must be positive, --prestream non-negative")
    if late_after is not None and not 0 < late_after <= 1.0:
        raise UsageError(f"--late-after must be in (0, 1] s, got {late_after}")
    if not 0.1 <= speed_up <= 20:
        raise UsageError(f"--speed-up must be in [0.1, 20], got {speed_up}")
    from ..control.connection import parse_connection

    with options({"connect": "--connect"}):
        parse_connection(connect)
    if (controller is None) == (not identify_in_flight):
        raise UsageError("give a controller file or --identify-in-flight (one of them)")
    if not identify_in_flight and (engage_below, disengage_above, identify_every, inflight_log, probe_every) != (None, None, 5.0, None, None):
        raise UsageError("--engage-below, --disengage-above, --identify-every, --probe-every and --log need --identify-in-flight")
    settings = LinkSettings(reference=tuple(ref + [0.0] * (2 - len(ref))), stale_after_s=stale_after, prestream_s=prestream,
                            request_offboard=not no_offboard, duration_s=duration, connect_timeout_s=connect_timeout,
                            late_after_s=late_after, speed_up=speed_up, target_system=target_system)
    if identify_in_flight:
        if trust_key is not None or no_offboard or prestream != 1.0:
            raise UsageError("--identify-in-flight makes its own controllers: --trust-key, --no-offboard and --prestream "
                             "do not apply (the first setpoint goes with the OFFBOARD request)")
        if engage_below is not None and disengage_above is not None and disengage_above <= engage_below:
            raise UsageError(f"--disengage-above ({disengage_above:g} deg) must exceed --engage-below ({engage_below:g} deg)")
        return _identify_in_flight(connect, settings, profile, limits, engage_below, disengage_above, identify_every,
                                   probe_every, inflight_log, as_json)
    runner = Runner.load(input_path(controller), trust_key, limits)
    kind = (f"shaper {runner.document['shaper']['type']}, {runner.shaper.duration_s:.2f} s" if runner.setpoint == "velocity"
            else f"horizon {runner.qp.horizon}")
    info(f"loaded {controller}: ts {runner.ts} s, {kind}, self-tests passed; connecting {connect}")
    link = OffboardLink(runner, connect, settings)
    result = link.run()
    if result["ignored_messages"]:
        warn(f"ignored {sum(result['ignored_messages'].values())} message(s) from MAVLink senders other than the autopilot "
             f"{result['autopilot']}: " + ", ".join(f"{n} from {k}" for k, n in result["ignored_messages"].items()))
    result.update(controller=str(controller), connect=connect, type_mask=link.type_mask, ts=runner.ts)
    if result["stopped"]:
        if as_json:
            emit(result, True)
        raise DataError(f"stopped commanding after {result['setpoints_sent']} setpoints: {result['stopped']} "
                        "(PX4's offboard-loss failsafe takes over)", connect)
    emit(result, as_json, f"sent {result['setpoints_sent']} setpoints in {result['seconds']:.1f} s "
                          f"(worst tick {result['worst_tick_ms']:.2f} ms)")


def _identify_in_flight(connect: str, settings, profile, limits, engage_below, disengage_above, identify_every: float,
                        probe_every: float | None, log: Path | None, as_json: bool) -> None:
    """run-controller --identify-in-flight: control.offboard.InflightLink with the in-process hand-over's
    logic (control.inflight.Handover), results used as soon as they arrive (latency_s 0)."""
    from ..control.inflight import Handover, HandoverSettings
    from ..control.offboard import InflightLink
    from ..runner import Runner

    from .common import write_json_lines

    # each document's self-tests are replayed in the identification worker (control.offboard.identification_worker)
    handover = Handover(profile.ts, lambda document: Runner(document, limits=limits, self_test=False),
                        HandoverSettings(identify_every_s=identify_every, engage_below_deg=engage_below,
                                         disengage_above_deg=disengage_above, watch_every_s=probe_every, latency_s=0.0))
    info(f"identifying in flight on {connect}: listening while the vehicle's PID flies, an identification every "
         f"{identify_every:g} s from {handover.settings.first_after_s:g} s on (ts {profile.ts} s)"
         + ("" if probe_every is None else f"; probing the engaged controller every {probe_every:g} s"))
    link = InflightLink(handover, connect, settings)
    result = link.run()
    if result.get("ignored_messages"):
        warn(f"ignored {sum(result['ignored_messages'].values())} message(s) from MAVLink senders other than the autopilot "
             f"{result['autopilot']}: " + ", ".join(f"{n} from {k}" for k, n in result["ignored_messages"].items()))
    result.update(identify_in_flight=True, connect=connect, ts=profile.ts, log=None if log is None else str(log))
    engaged = ("no controller engaged" if result["engaged_at_s"] is None else
               f"MPC first engaged at {result['engaged_at_s']:.1f} s, {result['engagements']} engagement(s), "
               f"{result['disengagements']} disengagement(s), {result['offboard_s']:.1f} s in OFFBOARD")
    if result["stopped_engaged"]:  # a safety stop while the MPC flew (no log: the command failed)
        if as_json:
            emit(result, True)
        raise DataError(f"stopped after {result['seconds']:.1f} s ({engaged}): {result['stopped']} "
                        "(handed back to the vehicle's PID)", connect)
    if log is not None:
        write_json_lines(log, handover.events)
    if result["stopped"]:  # while the PID flew: the vehicle's stream ended, so did the run
        info(f"the run ended after {result['seconds']:.1f} s while the vehicle's PID flew: {result['stopped']}")
    emit(result, as_json, f"{result['identifications']} identifications ({result['passed']} passed) in "
                          f"{result['seconds']:.1f} s; {engaged}; tick p99 {result['tick_us']['p99'] / 1e3:.2f} ms")
