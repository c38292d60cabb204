"""`payloadctl simulate`: fly the simulated plant and write a ULog, tlog, MCAP or flight table."""

from __future__ import annotations

import math
from pathlib import Path

import typer

from ..errors import DataError

from .errors import UsageError, options
from .app import app
from .common import DEFAULT_PROFILE, JSON_OPTION, emit, info, input_path, output_option, reads, write_json_lines, writes

FORMATS = {".ulg": "ulog", ".tlog": "tlog", ".mcap": "mcap", ".parquet": "parquet"}


def output_format(path: Path) -> str:
    """The format an output path's extension asks for (UsageError otherwise), checked before any work."""
    fmt = FORMATS.get(path.suffix.lower())
    if fmt is None:
        raise UsageError(f"unknown output extension {path.suffix or '(none)'!r} (use {', '.join(FORMATS)})", str(path))
    folder = path.parent if str(path.parent) else Path(".")
    if not folder.is_dir():
        raise UsageError(f"output folder {folder} does not exist", str(path))
    if path.is_dir():
        raise UsageError("output path is a folder", str(path))
    return fmt


def truth_sidecar_path(path: Path) -> Path:
    """The ground-truth sidecar written beside a simulated .tlog (`NAME.tlog.truth.json`)."""
    return path.with_name(path.name + ".truth.json")


def truth_sidecar(path: Path) -> dict:
    """{description: path} of the file `simulate` writes beside its output: the sidecar of a .tlog."""
    return {"the truth sidecar": truth_sidecar_path(path)} if FORMATS.get(path.suffix.lower()) == "tlog" else {}


def write_simulation(path: Path, fmt: str, result, profile, max_rate_hz: float | None) -> list[str]:
    """Write `result` atomically in `fmt`; returns the paths written (a tlog gets a truth sidecar)."""
    from ..store.atomic import atomic_path, write_json
    from ..store.flight import validate_flight, write_flight

    flight = result.to_flight(profile.ts, profile.summary())
    if fmt == "parquet":
        write_flight(path, flight)
        return [str(path)]
    try:  # a log is checked as the flight table that ingest will make of it: nothing it then refuses
        validate_flight({c: flight.column(c) for c in flight.names}, flight.meta)
    except DataError as exc:
        raise DataError(f"{exc.message} (not written)", str(path)) from None
    with atomic_path(path) as tmp, open(tmp, "wb") as fh:
        if fmt == "ulog":
            from ..logs.ulog_writer import write_sim_ulog

            write_sim_ulog(fh, result, profile, max_rate_hz)
        elif fmt == "tlog":
            from ..logs.tlog_writer import write_sim_tlog

            write_sim_tlog(fh, result, max_rate_hz)
        else:
            from ..logs.mcap_writer import write_sim_mcap

            write_sim_mcap(fh, result, max_rate_hz)
    if fmt != "tlog":
        return [str(path)]
    sidecar = truth_sidecar_path(path)
    try:
        write_json(sidecar, result.ground_truth())
    except BaseException:
        path.unlink(missing_ok=True)
        raise
    return [str(path), str(sidecar)]


def _pair(text: str, option: str) -> tuple[float, float]:
    try:
        n, e = (float(v) for v in text.split(","))
    except ValueError:
        raise UsageError(f"{option} takes two numbers N,E, got {text!r}") from None
    if not (math.isfinite(n) and math.isfinite(e)):
        raise UsageError(f"{option} must be finite, got {text!r}")
    return n, e


#: the longest flight simulated [s]: two hours, 1.4 million log samples
MAX_DURATION_S = 7200.0
#: SimParams field -> the option that sets it (their SettingErrors name the option)
SIM_OPTIONS = {"length": "--length", "mass": "--mass", "length2": "--length2", "mass2": "--mass2",
               "vehicle_mass": "--vehicle-mass", "battery_v0": "--battery", "wind_mean": "--wind",
               "pivot_offset": "--pivot-offset", "pivot_damping": "--damping", "sensor_noise_std": "--sensor-noise"}


@app.command("simulate")
def simulate_command(
    output: Path = output_option("Log to write; the extension picks the format: .ulg (PX4 ULog), .tlog (MAVLink), .mcap (ROS 2), .parquet (flight table).", also=truth_sidecar),
    payload: str = typer.Option("single", "--payload", help="Payload: single (pendulum), double (elongated: two masses), none."),
    length: float = typer.Option(1.0, "--length", min=0.05, max=50.0, help="Cable length l [m] (double: upper link l1)."),
    mass: float = typer.Option(0.2, "--mass", help="Payload mass mp [kg] (double: upper mass m1)."),
    length2: float = typer.Option(0.6, "--length2", min=0.05, max=50.0, help="Double pendulum: lower link l2 [m]."),
    mass2: float = typer.Option(0.1, "--mass2", help="Double pendulum: lower mass m2 [kg]."),
    vehicle_mass: float = typer.Option(0.796, "--vehicle-mass", help="Vehicle mass m_q [kg] (Honeybee: 0.796)."),
    axes: str = typer.Option("n", "--axes", help="n: north only (2D); ne: north and east (3D)."),
    wind: float = typer.Option(0.0, "--wind", min=0.0, help="Mean wind speed [m/s]; gusts add 30% of it (std)."),
    wind_direction: float = typer.Option(0.0, "--wind-direction", help="Direction the wind blows toward, clockwise from north [deg]."),
    duration: float | None = typer.Option(None, "--duration", min=1.0, max=MAX_DURATION_S, help="Flight duration [s] (default 600; --scenario disturbance: 60)."),
    seed: int = typer.Option(0, "--seed", min=0, help="Random seed [integer]: schedule, gusts, sensor noise."),
    schedule_file: Path | None = reads(typer.Option(None, "--schedule", help="Scripted setpoint steps: CSV or TOML rows of time_s [s], vn_sp, ve_sp [m/s]; default: random steps (thesis Table 4.1).")),
    min_step: float = typer.Option(0.0, "--min-step", help="Random schedule: smallest setpoint magnitude [m/s]."),
    max_step: float = typer.Option(3.0, "--max-step", help="Random schedule: largest setpoint magnitude [m/s]."),
    pivot_offset: float = typer.Option(0.0, "--pivot-offset", min=0.0, help="Cable pivot below the vehicle's centre of mass [m]."),
    damping: float = typer.Option(0.005, "--damping", min=0.0, help="Pivot damping [N m s/rad]."),
    sensor_noise: float = typer.Option(0.3, "--sensor-noise", min=0.0, help="Swing-angle sensor noise std [deg], band-limited to 5 Hz."),
    battery: float = typer.Option(0.0, "--battery", min=0.0, help="Battery open-circuit voltage at take-off [V] (the simulated 4S pack: 11.2-17.4; 16.4 full, 14.8 nearly flat; the flight must end before it is empty): logs battery_v, which sags with the charge drawn and the current, and the hover thrust rises as it does (thrust follows throttle times voltage); 0: no battery model."),
    imu_offset: str = typer.Option("0.1,-0.05", "--imu-offset", help="IMU offset biasing the acceleration setpoint, north,east [m/s^2]."),
    profile_path: Path = reads(typer.Option(DEFAULT_PROFILE, "--profile", help="Vehicle profile (TOML): ADC calibration for adc_report, ts [s] of a .parquet output, the vehicle's [limits] on what a --controller file commands.")),
    log_rate: float | None = typer.Option(None, "--log-rate", min=0.1, max=200.0, help="Cap every logged stream at this rate [Hz] (default: PX4's rates, up to 200 Hz)."),
    scenario: str | None = typer.Option(None, "--scenario", help="disturbance: a 60 s hover, the payload released from a 15 deg swing, 3 m/s wind steps of 1 s at 15, 30 and 45 s (instead of a schedule)."),
    controller_file: Path | None = reads(typer.Option(None, "--controller", help="Closed loop: fly with this controller file: an MPC (export-mpc) in place of the PID velocity loop's horizontal acceleration, or a shaper (export-shaper) on its velocity setpoint.")),
    trust_key: Path | None = reads(typer.Option(None, "--trust-key", help="With --controller: accept only a controller file signed by this public key (.pub from `payloadctl keygen`).", dir_okay=False)),
    compare: str | None = typer.Option(None, "--compare", help="Also fly the same schedule, seed and noise with each of pid (the velocity PID alone), zv, zvd, two-mode (input shapers tuned to the closed-loop swing mode of --shaper-from, else of --controller's model), comma-separated, and report all under closed_loop with ratios to PID (metrics in docs/formats.md)."),
    compare_pid: bool = typer.Option(False, "--compare-pid", help="Alias of --compare pid."),
    shaper_from: Path | None = reads(typer.Option(None, "--shaper-from", help="Tune the --compare shapers from this length estimate (estimate-length: white-box pendulum) or MPC controller file.")),
    mavlink: str | None = typer.Option(None, "--mavlink", help="Fly as a PX4-like vehicle on this MAVLink link, in real time: udp:127.0.0.1:PORT listens (PORT 0 picks a free one, printed on stderr); udpout:, tcp:, tcpin: as in pymavlink; loopback addresses only. Starts at the first HEARTBEAT of a peer (e.g. run-controller --connect udpout:127.0.0.1:PORT)."),
    speed_up: float = typer.Option(1.0, "--speed-up", help="With --mavlink: run this many times faster than real time [1] (the clock in the messages stays the vehicle's); give the peer the same (run-controller --speed-up)."),
    offboard_loss: float = typer.Option(1.0, "--offboard-loss-timeout", help="With --mavlink: PX4's COM_OF_LOSS_T [s of vehicle time]: OFFBOARD falls back to hold (AUTO.LOITER) when no valid setpoint came for this long."),
    peer_timeout: float = typer.Option(30.0, "--peer-timeout", help="With --mavlink: give up (exit 3) when no peer HEARTBEAT arrives within this [s of wall time]."),
    identify_in_flight: bool = typer.Option(False, "--identify-in-flight", help="Identify in the air: the PID flies from take-off; every --identify-every s the flight so far is searched (DMDc), a controller designed and guarded (its swing mode against the identified model's and the recursive model's); the MPC takes over only when one passes, the swing is below --engage-below and no setpoint changed for 3 s, and hands back to the PID when the swing grows past twice the controller's soft swing bound. While it flies, a change of the payload (the pendulum's frequency, fitted from the swing, velocity and command, moved over 15 %: a cable length change) starts a 10 s probe (a +-0.3 m/s^2 dither on its north command) whose controller replaces it; no change, no probe. Reports the engagement time and the swing before and after it against the PID alone (with --compare pid); an identification's result is used 2 s of flight after its data end. With --mavlink the vehicle flies its PID and the peer identifies (run-controller --identify-in-flight, with the same --speed-up): the report then takes the first OFFBOARD entry as the engagement."),
    engage_below: float | None = typer.Option(None, "--engage-below", min=0.1, max=45.0, help="With --identify-in-flight: engage the MPC only while the swing (its largest over the last swing period) is below this [deg] (default: half the controller's soft swing bound, 5.2 deg at the default reference acceleration)."),
    identify_every: float = typer.Option(5.0, "--identify-every", min=1.0, max=120.0, help="With --identify-in-flight: seconds of flight between identifications while the PID flies [s] (the first after 15 s)."),
    inflight_log: Path | None = writes(typer.Option(None, "--log", help="With --identify-in-flight: write every identification and decision here, one JSON object a line (times in s from take-off; wall_s the identification's wall time).", dir_okay=False)),
    change_at: float | None = typer.Option(None, "--change-at", min=0.0, help="Change the payload mid-flight at this time [s from the start] (a payload picked up or dropped, a cable winched): to --change-length and/or --change-mass; the autopilot is not told."),
    change_length: float | None = typer.Option(None, "--change-length", min=0.05, max=50.0, help="With --change-at: the cable length from then on [m] (double: the upper link)."),
    change_mass: float | None = typer.Option(None, "--change-mass", help="With --change-at: the payload mass from then on [kg] (double: the upper mass)."),
    probe_every: float | None = typer.Option(None, "--probe-every", min=10.0, max=600.0, help="With --identify-in-flight: while the MPC flies, start a 10 s probe every this many seconds [s] (a +-0.3 m/s^2 dither on its north command, the probe's data identified by the recursive fit) and swap in a controller whose swing mode moved more than 10 %, besides the probes a detected payload change starts; the dither costs swing (default: no periodic probes)."),
    as_json: bool = JSON_OPTION,
) -> None:
    """Simulate a flight of a velocity-controlled multirotor carrying a suspended payload.

    The plant: a PX4-like velocity PID (50 Hz) and a first-order attitude/thrust lag driving a
    point-mass vehicle with a nonlinear single or double pendulum, wind gusts, a noisy swing
    sensor and an IMU offset. Same arguments, byte-identical output; ground truth travels in
    the file (a .truth.json sidecar beside a .tlog).
    """
    fmt = output_format(output)
    compared = _compare_list(compare, compare_pid, controller_file or mavlink or identify_in_flight or None, shaper_from)
    if probe_every is not None and not identify_in_flight:
        raise UsageError("--probe-every needs --identify-in-flight")
    _check_inflight(identify_in_flight, engage_below, identify_every, inflight_log, controller_file, mavlink,
                    change_at, change_length, change_mass, probe_every)
    if scenario not in (None, "disturbance"):
        raise UsageError(f"--scenario must be 'disturbance', got {scenario!r}")
    if scenario is not None and schedule_file is not None:
        raise UsageError("--scenario and --schedule exclude each other")
    from ..sim import SimParams, disturbance_scenario, random_step_schedule, simulate
    from ..store.atomic import sha256_file
    from ..store.profile import read_profile
    from ..store.schedule import read_schedule

    profile = read_profile(profile_path)
    with options(SIM_OPTIONS):
        params = SimParams(
            payload=payload, length=length, mass=mass, length2=length2, mass2=mass2, vehicle_mass=vehicle_mass,
            axes=axes, wind_mean=wind, wind_direction_deg=wind_direction, pivot_offset=pivot_offset,
            pivot_damping=damping, sensor_noise_std=math.radians(sensor_noise), imu_accel_offset=_pair(imu_offset, "--imu-offset"),
            battery_v0=battery,
        )
    payload_change = None
    if change_at is not None:
        import dataclasses

        with options({**SIM_OPTIONS, "length": "--change-length", "mass": "--change-mass"}):
            payload_change = (change_at, dataclasses.replace(params, length=change_length or params.length,
                                                             mass=params.mass if change_mass is None else change_mass))
    if scenario == "disturbance":
        params, schedule, scenario_duration = disturbance_scenario(params)
        duration = scenario_duration if duration is None else duration
    duration = 600.0 if duration is None else duration
    if scenario is None and schedule_file is not None:
        schedule = read_schedule(schedule_file)
    elif scenario is None:
        schedule = random_step_schedule(duration, seed, axes, min_step=min_step, max_step=max_step)
    runner = None
    if mavlink is not None:
        if controller_file is not None:
            raise UsageError("--mavlink and --controller exclude each other (the MAVLink peer is the controller)")
        mavlink = check_vehicle_link(mavlink, speed_up, offboard_loss, peer_timeout)
    elif (speed_up, offboard_loss, peer_timeout) != (1.0, 1.0, 30.0):
        raise UsageError("--speed-up, --offboard-loss-timeout and --peer-timeout need --mavlink")
    if controller_file is not None:  # closed loop with the onboard runner (an MPC or a shaper file)
        from ..runner import Runner

        runner = Runner.load(input_path(controller_file), trust_key, profile.limits)
    elif trust_key is not None:
        raise UsageError("--trust-key needs --controller")
    shapers = _shapers(compared, shaper_from or controller_file, profile, profile_path)
    from ..control.closed_loop import RunnerHook, fly

    hook = None
    if mavlink is not None:
        with options({"duration": "--duration", "change_at": "--change-at"}):
            result = fly_over_mavlink(params, schedule, duration, seed, mavlink, speed_up, offboard_loss, peer_timeout,
                                      payload_change)
    elif identify_in_flight:
        from ..control.inflight import HandoverSettings, InflightHook

        from ..runner import Runner

        hook = InflightHook(lambda document: Runner(document, limits=profile.limits), profile.ts,
                            HandoverSettings(identify_every_s=identify_every, engage_below_deg=engage_below,
                                             watch_every_s=probe_every))
        info(f"identifying in flight every {identify_every:g} s from {hook.handover.settings.first_after_s:g} s on "
             f"({duration:g} s of simulated flight)")
        with options({"duration": "--duration", "change_at": "--change-at"}):
            result = simulate(params, schedule, duration, seed, controller=hook, payload_change=payload_change)
    else:
        if runner is not None:
            runner.reset()
        with options({"duration": "--duration", "change_at": "--change-at"}):
            result = simulate(params, schedule, duration, seed, controller=RunnerHook(runner) if runner is not None else None,
                              payload_change=payload_change)
    if inflight_log is not None:
        write_json_lines(inflight_log, hook.handover.events)
    written = write_simulation(output, fmt, result, profile, log_rate)

    truth = result.ground_truth()
    summary = {
        "output": str(output), "format": fmt, "files": written, "bytes": output.stat().st_size,
        "sha256": sha256_file(output), "duration_s": duration, "seed": seed, "payload": payload, "axes": axes,
        "payload_mass_kg": truth["payload_mass_kg"], "cable_length_m": truth["cable_length_m"],
        "hover_thrust_true": truth["hover_thrust_true"], "swing_frequency_rad_s": truth["swing_frequency_rad_s"],
        "steps": len(schedule.time_s),
    }
    if mavlink is not None:
        summary["mavlink"] = result.truth["mavlink"]
    human_loop = ""
    if runner is not None or compared or mavlink is not None or hook is not None:  # closed-loop metrics, and the baselines on the same schedule, seed and noise
        from ..control.closed_loop import closed_loop_report

        # over MAVLink: the external controller's flight only where the vehicle flew OFFBOARD at all
        primary = (("mpc" if result.truth["mavlink"]["offboard_s"] > 0 else "pid") if mavlink is not None else
                   "in-flight" if hook is not None else
                   "pid" if runner is None else ("shaper" if runner.setpoint == "velocity" else "mpc"))
        flights = {primary: result}
        for name in compared:
            if name not in flights:
                if payload_change is None:
                    flights[name] = fly(params, schedule, duration, seed, shapers.get(name))
                else:
                    shaper = shapers.get(name)
                    if shaper is not None:
                        shaper.reset()
                    flights[name] = simulate(params, schedule, duration, seed, payload_change=payload_change,
                                             controller=None if shaper is None else RunnerHook(shaper))
        summary["closed_loop"], human_loop = closed_loop_report(flights)
    if mavlink is not None and identify_in_flight:
        from ..control.inflight import mavlink_spans

        summary["in_flight"] = mavlink_spans(result, flights.get("pid"))
        human_loop += _inflight_text(summary["in_flight"])
    if hook is not None:
        from ..control.inflight import span_report

        summary["in_flight"] = span_report(result, flights.get("pid"), hook)
        human_loop += _inflight_text(summary["in_flight"])
        if shapers:
            summary["shapers"] = {name: {"times_s": r.shaper.times_s.tolist(), "amplitudes": r.shaper.amplitudes.tolist(),
                                         "modes": r.document["shaper"]["modes"]} for name, r in shapers.items()}
    emit(summary, as_json, f"wrote {output} ({fmt}, {summary['bytes'] / 1e6:.2f} MB, {duration:g} s, seed {seed}){human_loop}")


COMPARE_NAMES = ("pid", "zv", "zvd", "two-mode")


def _check_inflight(identify: bool, engage_below, identify_every, log, controller, mavlink, change_at, change_length,
                    change_mass, probe_every) -> None:
    """The in-flight and payload-change options, checked before any work."""
    if not identify and (engage_below is not None or identify_every != 5.0 or log is not None):
        raise UsageError("--engage-below, --identify-every and --log need --identify-in-flight")
    if identify and controller is not None:
        raise UsageError("--identify-in-flight and --controller exclude each other (the controller is made in flight)")
    if identify and mavlink is not None and (engage_below is not None or identify_every != 5.0 or log is not None
                                             or probe_every is not None):
        raise UsageError("with --mavlink the peer identifies: give --engage-below, --identify-every, --probe-every and "
                         "--log to run-controller --identify-in-flight")
    if (change_at is None) != (change_length is None and change_mass is None):
        raise UsageError("--change-at takes --change-length and/or --change-mass (and they need --change-at)")


def _inflight_text(report: dict) -> str:
    """The in-flight report in words."""
    if report["engaged_at_s"] is None:
        return ("\nin flight: no controller engaged" + (f" ({report['identifications']} identifications, "
                f"{report['passed']} passed)" if "identifications" in report else ""))
    text = f"\nin flight: MPC engaged at {report['engaged_at_s']:.1f} s" + (
        f" after {report['identifications']} identifications" if "identifications" in report else "")
    after = report.get("after")
    if after and after["ratio"] is not None:
        text += (f"; swing RMS after it {math.degrees(after['swing_rms_rad']):.2f} deg, PID over the same span "
                 f"{math.degrees(after['pid_swing_rms_rad']):.2f} deg ({after['ratio']:.2f}x)")
    return text


def _compare_list(compare: str | None, compare_pid: bool, controller, shaper_from) -> list[str]:
    """The --compare names (with --compare-pid's pid), checked before any work; `controller`:
    the --controller file or the --mavlink peer, if any."""
    names = [n.strip() for n in (compare or "").split(",") if n.strip()]
    if compare_pid and "pid" not in names:
        names.insert(0, "pid")
    unknown = [n for n in names if n not in COMPARE_NAMES]
    if unknown:
        raise UsageError(f"--compare: unknown controller {unknown[0]!r} (choose from {', '.join(COMPARE_NAMES)})")
    if names and controller is None and shaper_from is None:
        raise UsageError("--compare and --compare-pid need --controller or --shaper-from (or --mavlink, for pid)")
    if shaper_from is not None and not any(n != "pid" for n in names):
        raise UsageError("--shaper-from needs --compare with a shaper (zv, zvd, two-mode)")
    return names


def _shapers(names: list[str], source, profile, profile_path) -> dict:
    """{name: ShaperRunner} of the shapers among the --compare names, tuned from `source`."""
    wanted = [n for n in names if n != "pid"]
    if not wanted:
        return {}
    from ..control.shaper import shaper_document
    from ..runner import ShaperRunner
    from ..store.controller import seal
    from .shaping import design_shaper, swing_modes_from, vehicle_gains

    modes, provenance = swing_modes_from(Path(source), vehicle_gains(profile, str(profile_path)), profile.ts)
    out = {}
    for name in wanted:
        doc = shaper_document(design_shaper(name, modes, source), name, modes[:2] if name == "two-mode" else modes[:1],
                              provenance["ts"], provenance)
        out[name] = ShaperRunner(seal(doc), limits=profile.limits)
    return out


def check_vehicle_link(connect: str, speed_up: float, offboard_loss: float, peer_timeout: float) -> str:
    """The pymavlink string of `connect` (logs.connection's forms); UsageError unless it is a
    network link on a loopback address and the timing options are finite and in range (a
    simulated vehicle never listens on the network)."""
    import ipaddress

    from ..control.connection import parse_connection

    with options({"connect": "--mavlink"}):
        link = parse_connection(connect)
    if link.kind == "serial":
        raise UsageError(f"--mavlink: the simulated vehicle uses a network link (udp://, tcp://), not a serial device, got {connect!r}")
    try:
        loopback = link.host == "localhost" or ipaddress.IPv4Address(link.host).is_loopback
    except ValueError:
        loopback = False
    if not loopback:
        raise UsageError(f"--mavlink: the simulated vehicle only uses loopback addresses (127.0.0.0/8, localhost), got {link.host!r}")
    if link.port == 0 and link.kind != "udpin":
        raise UsageError("--mavlink: port 0 (a free port) only for udp:/udpin:, which listen")
    if not (0.1 <= speed_up <= 20):
        raise UsageError(f"--speed-up must be in [0.1, 20], got {speed_up}")
    if not (0.1 <= offboard_loss <= 60):
        raise UsageError(f"--offboard-loss-timeout must be in [0.1, 60] s, got {offboard_loss}")
    if not (0 < peer_timeout <= 3600):
        raise UsageError(f"--peer-timeout must be in (0, 3600] s, got {peer_timeout}")
    return link.pymavlink


def fly_over_mavlink(params, schedule, duration: float, seed: int, connect: str, speed_up: float,
                     offboard_loss: float, peer_timeout: float, payload_change=None):
    """The simulated flight as a PX4-like vehicle on `connect` (sim.mavlink_vehicle), with its
    MAVLink record in the result (and the payload changed mid-flight as `payload_change` says: sim.simulate's);
    mode changes are reported on stderr as they happen."""
    from ..sim import simulate
    from ..sim.mavlink_vehicle import MavlinkVehicle

    # the plant's compiled kernels load on their first call: a one-second flight first, so that
    # loading them (up to a second on a busy machine) never pauses the live stream the peer checks
    simulate(params, schedule, 1.0, seed)
    with MavlinkVehicle(connect, speed_up, offboard_loss, params.control_rate_hz, on_event=info) as vehicle:
        info(f"vehicle on {vehicle.address}: waiting up to {peer_timeout:g} s for a peer HEARTBEAT")
        vehicle.wait_for_peer(peer_timeout)
        info(f"peer connected: flying {duration:g} s at {speed_up:g}x real time in POSCTL")
        result = simulate(params, schedule, duration, seed, controller=vehicle, payload_change=payload_change)
    vehicle.record(result)
    info(f"flight over: {vehicle.received} setpoints taken, {sum(vehicle.rejected.values())} refused, "
         f"final mode {result.truth['mavlink']['final_mode']}, worst lag behind the clock {1e3 * vehicle.worst_lag_s:.1f} ms")
    return result
