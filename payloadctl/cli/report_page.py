"""`payloadctl report`'s second half: read one flight's artefacts back (store/), compute the
figures and numbers (report/), write report.json and report.html atomically. Runs in the
flight's folder, after the stages (cli/report.py)."""

from __future__ import annotations

import platform
from pathlib import Path

import numpy as np

from ..errors import PayloadctlError
from ..report import content as C
from ..report import figures as F
from .report_files import ARTEFACTS, CURVE_ACCELS

#: canonical columns a user expects a flight to have (the rest of table.COLUMNS are optional)
EXPECTED = ("vn", "ve", "vd", "vn_sp", "ve_sp", "an_sp", "ae_sp", "swing_n", "swing_e", "hover_thrust", "battery_v",
            "qw", "qx", "qy", "qz")
VERSIONED = ("numpy", "scipy", "pandas", "pyarrow", "matplotlib", "osqp", "numba", "pyulog", "pymavlink")


def _guard(doc: dict, section: str, function):
    """Run one section's reader; a failure there becomes a 'page' note instead of a lost page."""
    try:
        return function()
    except (PayloadctlError, KeyError, ValueError, OSError) as exc:
        doc["stages"].append({"name": f"page: {section}", "status": "failed", "command": "",
                              "error": f"{exc.__class__.__name__}: {exc}", "exit_code": 3})
        return None


def assemble_flight(job: dict, st, profile, table: str, baseline) -> tuple[dict, dict]:
    """(report.json document, {figure name: SVG}) of the flight in the current folder, its first
    sections (the flight, white box, identification): they need none of the closed-loop stages,
    so they are drawn while those run. `assemble_controller` completes both."""
    doc = {"schema": C.SCHEMA, "schema_version": C.VERSION, "name": job["name"], "stages": st.records,
           "flight": {}, "whitebox": None, "identification": None, "controller": None}
    figures: dict[str, str] = {}
    if st.ok("ingest"):
        _guard(doc, "flight", lambda: _flight(doc, figures, st, profile, table))
    if st.ok("estimate-mass") and st.ok("estimate-length"):
        _guard(doc, "white box", lambda: _whitebox(doc, figures, st, profile, table))
    if st.ok("search") and st.ok("predict"):
        _guard(doc, "identification", lambda: _identification(doc, figures, st, baseline))
    return doc, figures


def assemble_controller(doc: dict, figures: dict, job: dict, st, profile_path: str, plant: dict | None) -> None:
    """The controller section and the provenance, once every stage has run (`assemble_flight`'s sequel)."""
    _guard(doc, "controller", lambda: _controller(doc, figures, st, plant))
    doc["provenance"] = _provenance(job, profile_path)


def write_page(doc: dict, figures: dict) -> None:
    """report.json and report.html in the current folder, each atomically, committed at once."""
    from ..report.page import render_flight_page
    from ..store.atomic import transaction, write_bytes, write_json

    with transaction():
        write_json("report.json", doc)
        write_bytes("report.html", render_flight_page(doc, figures).encode())


def _read_json(path: str) -> dict:
    from ..store.atomic import read_json

    return read_json(path)


def _flight(doc, figures, st, profile, table):
    from ..store.flight import read_flight

    flight = read_flight("flight.parquet")
    params = flight.meta["history"][0]["params"]
    names = set(flight.names)
    sensor = profile.swing_source
    warnings = list(flight.meta.get("warnings", []))
    if sensor == "none":
        warnings.append("no swing sensor in the profile: the swing is estimated from velocity and attitude (estimate-swing)")
    compensation = (_read_json("mass.json") if st.ok("estimate-mass") else {}).get("voltage_compensation") or {}
    if compensation and not compensation.get("applied"):
        warnings.append(f"payload mass not compensated for battery sag: {compensation.get('reason')}")
    if flight.meta.get("gaps"):
        warnings.append(f"{len(flight.meta['gaps'])} gap(s) interpolated over (ingest --max-gap)")
    warnings += st.warnings
    time = flight.column("time")
    doc["flight"] = {
        "vehicle": profile.name, "vehicle_mass_kg": float(profile.vehicle_mass_kg),
        "log": flight.meta.get("source", {}).get("name", ""), "format": params.get("format"),
        "start_s": float(params["start"]), "end_s": float(params["end"]), "duration_s": float(time[-1] - time[0]),
        "window_reason": _window_reason(params),
        "signals": [c for c in flight.names if c != "time"], "missing": [c for c in EXPECTED if c not in names],
        "swing_source": "measured by the swing sensor" if sensor != "none" else "estimated (no swing sensor)",
        "warnings": warnings, "samples": len(time), "ts_s": float(flight.ts),
    }
    t = time - time[0]
    vn = flight.column("vn")
    ve = flight.column("ve") if "ve" in names else np.zeros_like(vn)
    figures["trajectory"] = F.trajectory(C.integrate_position(vn, flight.ts), C.integrate_position(ve, flight.ts))
    axes = [a for a in ("vn", "ve") if a in names and f"{a}_sp" in names]
    figures["velocity"] = F.velocity_tracking(t, {a: flight.column(a) for a in axes}, {a: flight.column(f"{a}_sp") for a in axes})
    if "hover_thrust" in names:
        reference = _read_json("mass.json").get("hover_thrust_reference") if st.ok("estimate-mass") else None
        figures["hover_thrust"] = F.hover_thrust(t, flight.column("hover_thrust"), reference)
    measured = {a: flight.column(a) for a in ("swing_n", "swing_e") if a in names and sensor != "none"}
    estimated = {}
    if st.ok("estimate-swing"):
        swung = read_flight("swing.parquet")
        estimated = {a: swung.column(f"{a}_est") for a in ("swing_n", "swing_e") if f"{a}_est" in swung.names}
    if measured or estimated:
        figures["swing"] = F.swing_angles(t, measured, estimated)


def _whitebox(doc, figures, st, profile, table):
    from ..control.mpc import cart_pendulum_model, swing_mode
    from ..store.flight import read_flight
    from ..whitebox import length as wl
    from ..whitebox.cart_pendulum import cart_pendulum

    from ..store.estimates import read_length_estimate, read_mass_estimate

    mass, length = read_mass_estimate("mass.json"), read_length_estimate("length.json")
    ts = float(profile.ts)
    a, b = cart_pendulum(float(mass["vehicle_mass_kg"]), float(mass["payload_mass_kg"]),
                         float(length["effective_length_m"]), ts, max(float(length.get("damping_per_s") or 0.0), 0.0))
    # (a regression on a flight without a payload can fit a slightly negative damping: no swing to damp)
    mode = swing_mode(cart_pendulum_model(a, b, ts))
    doc["whitebox"] = {
        "payload_mass_kg": float(mass["payload_mass_kg"]), "payload_mass_std_kg": float(mass["std_kg"]),
        "mass_method": (f"recursive least squares on the extra hover thrust (thesis sec. 4.3.1), {mass['samples_used']} of "
                        f"{mass['samples_total']} samples, thrust curve {mass['thrust_curve_source']}, reference hover thrust "
                        f"{mass['hover_thrust_reference']:.4f}"),
        "mass_error_kg": mass.get("error_kg"),
        "cable_length_m": float(length["cable_length_m"]), "effective_length_m": float(length["effective_length_m"]),
        "length_method": (f"{length['method']}: pendulum equation on the moving pivot, R^2 {length['r_squared']:.3f}"
                          if length["method"] == "regression" else f"{length['method']}: swing frequency, eq. 4.3"),
        "damping_per_s": length.get("damping_per_s"), "swing_mode": C.swing_mode_list(mode)[0] if mode else None,
    }
    flight = read_flight(table)
    report = wl.estimate_length(flight, profile, "regression", "n", payload_mass_kg=float(mass["payload_mass_kg"]),
                                name=table)  # the figure behind length.json: the same function, the same defaults
    est = report.estimate
    if est.fit is not None:
        figures["length_fit"] = F.length_regression(est.fit["time_index"] * flight.ts, est.fit["rhs"], est.fit["lhs"],
                                                    est.effective_length_m, est.r_squared)


def _identification(doc, figures, st, baseline):
    from ..control.mpc import swing_mode
    from ..store.model import read_model, read_prediction
    from ..models.search.result import SearchResult
    from ..store.search import read_search

    rows, meta = read_search("search.parquet")
    result = SearchResult.from_table(rows, meta)
    search = {**meta["selection"], "method": meta["method"], "notes": meta.get("notes", []),
              "combinations": int(len(result.rows(result.scope)))}
    predicted = read_prediction("prediction.parquet")[1]
    sel = search.get("selected") or {}
    model = read_model("model.json")
    if search["select"] == "ensemble":
        pick = f"ensemble of {len(sel.get('ensemble', []))} models, q <= {sel.get('delays')}"
    else:
        pick = f"q = {sel.get('delays')}, p = {sel.get('rank')}, {sel.get('train_seconds', 0):g} s training"
    where = "on the test window (optimistic)" if search["select_on"] == "test" else "on validation folds inside the training span"
    why = (f"--select {search['select']} {where}"
           + (f": validation NMAE {sel['validation_nmae']:.4f} +/- {sel['validation_spread']:.4f}" if sel.get("validation_nmae") is not None else "")
           + (", input offset and rows refined" if search.get("auto") or search["select"] == "ensemble" else "")
           + f"; {search['combinations']} combinations scored.")
    ident = {"method": search["method"], "pick": pick, "why": why, "select": search["select"],
             "delays": int(model.delays), "rank": int(model.rank), "test_nmae": float(predicted["nmae_mean"]),
             "test_nmae_per_output": predicted["nmae"], "rollout_starts_s": predicted["starts_s"],
             "whitebox_test_nmae": read_prediction("prediction-whitebox.parquet")[1]["nmae_mean"] if st.ok("predict white box") else None,
             "notes": search.get("notes", [])}
    modes = {"identified": swing_mode(model)}
    if doc.get("whitebox") and doc["whitebox"].get("swing_mode"):
        modes["white box"] = doc["whitebox"]["swing_mode"]
    ident["swing_modes"] = {k: C.swing_mode_list(v)[0] for k, v in modes.items() if v}
    if baseline is not None:
        arx, pred = baseline
        ident["baseline"] = {"method": "ARX least squares", "lags": int(arx.delays),
                             "online_offset": "online_offset" in arx.options, "test_nmae": pred.nmae_mean,
                             "test_nmae_per_output": pred.summary()["nmae"],
                             "model_to_baseline": float(predicted["nmae_mean"]) / pred.nmae_mean}
    doc["identification"] = ident

    rows = result.rows(result.scope)
    c = result.columns
    key = "nmae_mean" if search["select_on"] == "test" else "validation_nmae"
    values = np.asarray(c[key], dtype=float)[rows]
    figures["landscape"] = F.search_landscape(np.asarray(c["delays"])[rows], np.asarray(c["rank"])[rows], values,
                                              (model.delays, model.rank) if search["select"] != "ensemble" else None,
                                              "validation NMAE" if key == "validation_nmae" else "test NMAE")
    frame, _ = read_prediction("prediction.parquet")
    runs, outputs = int(frame["run"].max()) + 1, list(model.outputs)
    shape = (runs, len(frame) // runs)
    time = frame["time"].to_numpy().reshape(shape)
    measured = np.stack([frame[o].to_numpy().reshape(shape) for o in outputs], axis=2)
    lines = {"identified": np.stack([frame[f"{o}_predicted"].to_numpy().reshape(shape) for o in outputs], axis=2)}
    if baseline is not None and baseline[1].predicted.shape == measured.shape:
        lines["ARX baseline"] = baseline[1].predicted
    if st.ok("predict white box"):
        white, _ = read_prediction("prediction-whitebox.parquet")
        if len(white) == len(frame) and all(o in white for o in outputs):
            lines["white box"] = np.stack([white[f"{o}_predicted"].to_numpy().reshape(shape) for o in outputs], axis=2)
    figures["rollouts"] = F.rollouts(time, measured, lines, outputs)
    if ident["swing_modes"]:
        figures["modes"] = F.swing_modes({k: [v] for k, v in ident["swing_modes"].items()})


def _loop(summary: dict | None) -> dict | None:
    loop = (summary or {}).get("closed_loop")
    if not loop:
        return None
    out = {name: {k: m.get(k) for k in C.LOOP_KEYS if k in m} for name, m in loop.items() if name != "ratio"}
    out["ratio"] = loop.get("ratio", {})
    return out


def _window_reason(params: dict) -> str:
    """Why the flight table holds the window it holds: ingest's own account of --segment auto."""
    auto = params.get("segment_auto")
    if not auto:
        return "the whole log (no flying span could be told apart)"
    landing = "the log ends in the air" if auto.get("landing") is None else f"landing at {auto['landing']:.1f} s"
    take_off = "the log starts in the air" if auto.get("take_off") is None else f"take-off at {auto['take_off']:.1f} s"
    return (f"--segment auto kept {auto['kept_s']:.1f} s of {auto['logged_s']:.1f} s logged ({params['segment_span']}): "
            f"{take_off}, {landing}; {auto['reason']}; trimmed {auto['trimmed_start_s']:.1f} s after take-off and "
            f"{auto['trimmed_end_s']:.1f} s before landing (slack cable)")


def _controller(doc, figures, st, plant):
    from ..store.flight import read_flight

    from ..store.controller import read_controller

    steps = _loop(_read_json("closed-loop.json")) if st.ok("simulate steps") else None
    disturbance = _loop(_read_json("disturbance.json")) if st.ok("simulate disturbance") else None
    ident = doc.get("identification") or {}
    mpc = read_controller("controller.json") if st.ok("export-mpc") else {}
    shaper = read_controller("shaper.json") if st.ok("export-shaper") else {}
    doc["controller"] = {"plant": plant, "steps": steps, "disturbance": disturbance,
                         "reference_accel_mps2": (mpc.get("reference") or {}).get("acceleration_mps2"),
                         "horizon_s": mpc["horizon"] * mpc["ts"] if mpc else None,
                         "mpc_swing_frequency_hz": (mpc.get("swing_mode") or {}).get("frequency_hz"),
                         "built_on": (mpc.get("provenance") or {}).get("built_on"),
                         "shaper": {"kind": shaper["shaper"]["type"], "times_s": shaper["shaper"]["times_s"],
                                    "amplitudes": shaper["shaper"]["amplitudes"]} if shaper else None}
    variants = {}
    for accel in CURVE_ACCELS:
        if st.ok(f"simulate accel {accel:g}"):
            variants[accel] = (_loop(_read_json(f"closed-loop-accel{accel:g}.json")) or {}).get("mpc")
    curve = C.reference_accel_curve(steps, doc["controller"]["reference_accel_mps2"],
                                    {a: m for a, m in variants.items() if m})
    doc["controller"]["reference_accel_curve"] = curve
    doc["controller"]["verdict"] = C.verdict(steps, disturbance, ident.get("test_nmae"),
                                             (ident.get("baseline") or {}).get("test_nmae"), curve,
                                             doc["controller"]["reference_accel_mps2"])
    verdict, a = doc["controller"]["verdict"], doc["controller"]["verdict"]["reference_accel_mps2"]
    shaper_kind = (doc["controller"]["shaper"] or {}).get("kind", "")
    verdict["file"] = (ARTEFACTS[f"export-mpc accel {a:g}"] if a is not None
                       else "controller.json" if verdict["decision"] == "fly the MPC"
                       else "shaper.json" if verdict["decision"] == f"fly the {shaper_kind.upper()} shaper" else None)
    if any(p["controller"] == "mpc" and p["swing_rms_ratio"] is not None and p["rise_ratio"] is not None for p in curve):
        figures["reference_accel"] = F.reference_accel_curve(curve, C.THRESHOLDS)
    for name, path, title in (("steps", "closed-loop.parquet", "velocity steps"),
                              ("disturbance", "disturbance.parquet", "disturbance scenario")):
        stage = "simulate " + name
        if st.ok(stage):
            flown = read_flight(path)
            t = flown.column("time")
            who = "MPC" if st.ok("export-mpc") else "PID"
            figures[name] = F.closed_loop(t - t[0], flown.column("vn"), flown.column("vn_sp"), flown.column("swing_n"),
                                          f"{who}, {title}")


def _provenance(job: dict, profile_path: str) -> dict:
    import importlib.metadata as md

    from .. import __version__
    from ..store.atomic import sha256_file

    versions = {"payloadctl": __version__, "python": platform.python_version()}
    for package in VERSIONED:
        try:
            versions[package] = md.version(package)
        except md.PackageNotFoundError:
            versions[package] = "absent"
    inputs = {"flight log": job["log"], "profile": job["profile"], **({"reference": job["reference"]} if job["reference"] else {})}
    checksums = {f"{k}: {Path(v).name}": sha256_file(v) for k, v in inputs.items()}
    for path in sorted(Path(".").iterdir()):
        if path.is_file() and not path.name.startswith(".") and path.name not in ("report.json", "report.html"):
            checksums[path.name] = sha256_file(path)
    return {"versions": versions, "checksums": checksums}
