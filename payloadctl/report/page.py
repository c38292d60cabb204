"""The report's page: one self-contained HTML string (inline CSS and SVG; no script, no
network), readable on a phone and printable. Every number shown from report.json carries its
dotted key (data-key), so a reader or a test can check it against the file."""

from __future__ import annotations

import html

from .content import FLEET_COLUMNS, dig

CSS = """
body{font-family:system-ui,-apple-system,'Segoe UI',Roboto,sans-serif;margin:0 auto;max-width:60rem;padding:0 1rem 3rem;
line-height:1.45;color:#1b1b1b}
h1{font-size:1.5rem;margin:1.2rem 0 .3rem}h2{font-size:1.2rem;border-bottom:2px solid #ddd;padding-bottom:.2rem;margin-top:2rem}
h3{font-size:1rem;margin:1.2rem 0 .3rem}
table{border-collapse:collapse;margin:.5rem 0;font-size:.9rem;display:block;overflow-x:auto;max-width:100%}
td,th{border:1px solid #ddd;padding:.25rem .5rem;text-align:left;vertical-align:top}th{background:#f5f5f5}
figure{margin:.8rem 0;break-inside:avoid;page-break-inside:avoid}figure svg{width:100%;height:auto;display:block}
figcaption{font-size:.85rem;color:#555}code{font-size:.85rem;word-break:break-all}
.ok{color:#1a7f37}.failed{color:#b3261e;font-weight:600}.skipped{color:#8a6d00}
.verdict{font-size:1.2rem;font-weight:700;padding:.6rem .8rem;border-radius:.4rem;background:#eef6ee;display:inline-block}
.verdict.no{background:#fbeaea}.warn{background:#fff7e0;border-left:4px solid #e0a800;padding:.3rem .6rem;margin:.3rem 0}
@media print{body{max-width:none}h2{break-after:avoid}a{color:inherit}}
"""


def esc(value) -> str:
    return html.escape(str(value), quote=True)


def number(doc: dict, key: str, fmt: str = "{:.3f}", unit: str = "") -> str:
    """The value at `key` of `doc` formatted, tagged with its key; an en dash where absent."""
    value = dig(doc, key)
    if value is None:
        return "&ndash;"
    text = fmt.format(value)
    return f'<span class="n" data-key="{esc(key)}">{esc(text)}</span>' + (f" {esc(unit)}" if unit else "")


def _figure(figures: dict, name: str, caption: str) -> str:
    svg = figures.get(name)
    if svg is None:
        return ""
    return f'<figure data-figure="{esc(name)}">{svg}<figcaption>{esc(caption)}</figcaption></figure>'


def _rows(rows) -> str:
    return "".join("<tr>" + "".join(f"<td>{c}</td>" for c in row) + "</tr>" for row in rows)


def _table(head, rows) -> str:
    """A table; `head` None: a key-value table without a heading row."""
    top = "" if head is None else "<thead><tr>" + "".join(f"<th>{esc(h)}</th>" for h in head) + "</tr></thead>"
    return f"<table>{top}<tbody>" + _rows(rows) + "</tbody></table>"


def _summary(doc: dict) -> str:
    """The answer first: the verdict and the numbers a field engineer asks for after landing."""
    v = dig(doc, "controller.verdict.decision")
    verdict = (f'<p class="{"verdict no" if v == "do not fly" else "verdict"}">{esc(v)}</p>' if v else "")
    rows = [("payload", f'{number(doc, "whitebox.payload_mass_kg", unit="kg")} on {number(doc, "whitebox.cable_length_m", unit="m")}'),
            ("swing mode", f'{number(doc, "whitebox.swing_mode.frequency_hz", unit="Hz")}, damping ratio '
                           f'{number(doc, "whitebox.swing_mode.damping_ratio")}'),
            ("model test NMAE", f'{number(doc, "identification.test_nmae", "{:.4f}")} against the ARX baseline\'s '
                                f'{number(doc, "identification.baseline.test_nmae", "{:.4f}")}')]
    return '<div class="summary">' + verdict + _table(None, rows) + "</div>"


def _stage_note(doc: dict, *stages: str) -> str:
    """The failed (or skipped) stages among `stages`, each with its one-line error."""
    out = []
    for s in doc["stages"]:
        if s["name"] in stages and s["status"] != "ok":
            out.append(f'<p class="{esc(s["status"])}">{esc(s["name"])} {esc(s["status"])}: {esc(s.get("error", ""))}</p>')
    return "".join(out)


def _flight(doc: dict) -> str:
    f = doc["flight"]
    rows = [("vehicle", f'{esc(f.get("vehicle", ""))}, {number(doc, "flight.vehicle_mass_kg", "{:.3f}", "kg")}'),
            ("log", f'<code>{esc(f.get("log", ""))}</code> ({esc(f.get("format", ""))})'),
            ("duration used", number(doc, "flight.duration_s", "{:.1f}", "s")),
            ("window", f'{number(doc, "flight.start_s", "{:.2f}")} .. {number(doc, "flight.end_s", "{:.2f}")} s: '
                       f'{esc(f.get("window_reason", ""))}'),
            ("signals found", esc(", ".join(f.get("signals", [])))),
            ("signals missing", esc(", ".join(f.get("missing", [])) or "none")),
            ("swing", esc(f.get("swing_source", "")))]
    warnings = "".join(f'<p class="warn">{esc(w)}</p>' for w in f.get("warnings", []))
    return "<h2 id='flight'>1. The flight</h2>" + _table(None, rows) + (warnings or "<p>No warnings.</p>")


def _flight_itself(doc: dict, figures: dict) -> str:
    return ("<h2 id='flight-itself'>2. The flight itself</h2>"
            + _figure(figures, "trajectory", "Ground track, integrated from the logged velocity.")
            + _figure(figures, "velocity", "Velocity against the setpoint.")
            + _figure(figures, "hover_thrust", "PX4's hover-thrust estimate; dashed: the no-load reference.")
            + _figure(figures, "swing", "Swing angles: measured (grey) and, where the log has attitude, estimated."))


def _whitebox(doc: dict, figures: dict) -> str:
    w = doc.get("whitebox") or {}
    known = (f' (error {number(doc, "whitebox.mass_error_kg", "{:+.3f}")} kg against --known-mass)'
             if w.get("mass_error_kg") is not None else "")
    rows = [("payload mass", f'{number(doc, "whitebox.payload_mass_kg")} &plusmn; {number(doc, "whitebox.payload_mass_std_kg", "{:.3f}")} kg'
             + known, esc(w.get("mass_method", ""))),
            ("cable length", f'{number(doc, "whitebox.cable_length_m")} m (effective {number(doc, "whitebox.effective_length_m")} m)',
             esc(w.get("length_method", ""))),
            ("swing frequency", number(doc, "whitebox.swing_mode.frequency_hz", "{:.3f}", "Hz"),
             "eq. 4.3 with the estimated mass and length"),
            ("swing damping ratio", number(doc, "whitebox.swing_mode.damping_ratio", "{:.3f}"),
             "from the regression's damping d: zeta = d / (2 omega)")]
    body = _table(("quantity", "estimate", "method"), rows) if w else ""
    return ("<h2 id='whitebox'>3. White box</h2>" + _stage_note(doc, "ingest reference", "estimate-mass", "estimate-length")
            + body + _figure(figures, "length_fit", "The length regression: both sides of the pendulum equation."))


def _identification(doc: dict, figures: dict) -> str:
    i = doc.get("identification") or {}
    body = ""
    if i:
        body += (f'<p>Pick: <b>{esc(i.get("pick", ""))}</b>. {esc(i.get("why", ""))}</p>'
                 + _table(("model", "test NMAE (mean over outputs)", "per output"), [
                     ("identified (" + esc(i.get("method", "")) + ")", number(doc, "identification.test_nmae", "{:.4f}"),
                      esc(", ".join(f"{k} {v:.4f}" for k, v in (i.get("test_nmae_per_output") or {}).items()))),
                     (f'ARX baseline ({esc(i.get("baseline", {}).get("lags", ""))} output lags, least squares, same split)',
                      number(doc, "identification.baseline.test_nmae", "{:.4f}"),
                      esc(", ".join(f"{k} {v:.4f}" for k, v in (i.get("baseline", {}).get("test_nmae_per_output") or {}).items()))),
                     ("white box (pendulum on a cart)", number(doc, "identification.whitebox_test_nmae", "{:.4f}"), "")]))
        modes = [(esc(k), number(doc, f"identification.swing_modes.{k}.frequency_hz", "{:.3f}", "Hz"),
                  number(doc, f"identification.swing_modes.{k}.damping_ratio", "{:.3f}"))
                 for k in (i.get("swing_modes") or {})]
        if modes:
            body += "<h3>Swing modes</h3>" + _table(("source", "frequency", "damping ratio"), modes)
    return ("<h2 id='identification'>4. Identification</h2>"
            + _stage_note(doc, "smooth", "estimate-swing", "search", "predict", "predict white box", "baseline") + body
            + _figure(figures, "landscape", "Validation NMAE (test NMAE where the pick was made on the test window) over delays and rank.")
            + _figure(figures, "rollouts", "Test-window rollouts: measured against the identified model, the ARX baseline and the white box.")
            + _figure(figures, "modes", "Dominant swing mode of the identified model against the white box's."))


METRICS = (("swing RMS", "swing_rms_rad", "{:.4f}", "rad"), ("swing peak", "swing_peak_rad", "{:.4f}", "rad"),
           ("rise", "rise_time_s", "{:.2f}", "s"), ("settling", "settling_time_s", "{:.2f}", "s"))


def _loop_table(doc: dict, which: str) -> str:
    loop = dig(doc, f"controller.{which}") or {}
    names = [n for n in loop if n != "ratio"]
    if not names:
        return ""
    head = ("controller", *[f"{label} [{unit}]" for label, _, _, unit in METRICS], "swing RMS / PID", "rise / PID")
    rows = []
    for n in names:
        rows.append((esc(n), *[number(doc, f"controller.{which}.{n}.{key}", fmt) for _, key, fmt, _ in METRICS],
                     number(doc, f"controller.{which}.ratio.{n}.swing_rms_rad", "{:.2f}"),
                     number(doc, f"controller.{which}.ratio.{n}.rise_time_s", "{:.2f}")))
    return _table(head, rows)


def _curve(doc: dict, figures: dict) -> str:
    """The MPC's swing-vs-rise curve over --reference-accel, beside the shapers (ratios to PID's)."""
    points = dig(doc, "controller.reference_accel_curve") or []
    if not points:
        return ""
    key = "controller.reference_accel_curve"
    rows = [(esc(p["controller"]), number(doc, f"{key}.{i}.reference_accel_mps2", "{:.2f}") if p["controller"] == "mpc" else "",
             number(doc, f"{key}.{i}.swing_rms_ratio", "{:.2f}"), number(doc, f"{key}.{i}.rise_ratio", "{:.2f}"))
            for i, p in enumerate(points)]
    return ("<h3>Swing against rise: <code>export-mpc --reference-accel</code></h3>"
            "<p>The MPC exported with each reference ramp A and flown on the same steps, beside the shapers; "
            "lower A: less swing, slower rise.</p>"
            + _table(("controller", "A [m/s^2]", "swing RMS / PID", "rise / PID"), rows)
            + _figure(figures, "reference_accel", "Swing RMS against rise time, both as ratios to PID's on the velocity steps: "
                                                   "the MPC at each --reference-accel A, the ZV and ZVD shapers, PID at (1, 1); "
                                                   "dashed: the verdict's limits."))


def _controller(doc: dict, figures: dict) -> str:
    c = doc.get("controller") or {}
    v = c.get("verdict") or {}
    body = ""
    if v:
        cls = "verdict no" if v["decision"] == "do not fly" else "verdict"
        body += (f'<p class="{cls}" data-key="controller.verdict.decision">{esc(v["decision"])}</p>'
                 + (f'<p>The file to fly: <code data-key="controller.verdict.file">{esc(v["file"])}</code></p>'
                    if v.get("file") else "")
                 + "<ul>" + "".join(f"<li>{esc(r)}</li>" for r in v.get("reasons", [])) + "</ul>"
                 + "<p>Thresholds: " + esc("; ".join(f"{k} {val:g}" for k, val in v.get("thresholds", {}).items())) + "</p>")
    built = c.get("built_on") or {}
    if built:
        body += (f'<p>The MPC is built on the <span data-key="controller.built_on.model">{esc(built["model"])}</span> '
                 f'model: {esc(built.get("reason", ""))}.</p>')
    plant = c.get("plant") or {}
    if plant:
        body += (f'<p>Simulated plant (the estimates): payload {number(doc, "controller.plant.payload_mass_kg")} kg on '
                 f'{number(doc, "controller.plant.cable_length_m")} m, vehicle {number(doc, "controller.plant.vehicle_mass_kg")} kg; '
                 f'MPC reference ramp {number(doc, "controller.reference_accel_mps2", "{:.2f}", "m/s^2")}.</p>')
    body += "<h3>Velocity steps</h3>" + _loop_table(doc, "steps") + _figure(figures, "steps", "The MPC on the velocity steps.")
    body += _curve(doc, figures)
    body += ("<h3>Disturbance scenario</h3>" + _loop_table(doc, "disturbance")
             + _figure(figures, "disturbance", "The MPC in the disturbance scenario (payload released from 15 deg, wind steps)."))
    return ("<h2 id='controller'>5. Controller</h2>"
            + _stage_note(doc, "export-mpc", "export-shaper", "simulate steps", "simulate disturbance",
                          *(s["name"] for s in doc["stages"] if " accel " in s["name"])) + body)


def _provenance(doc: dict) -> str:
    p = doc.get("provenance") or {}
    versions = _table(("package", "version"), [(esc(k), esc(v)) for k, v in sorted((p.get("versions") or {}).items())])
    files = _table(("file", "sha256"), [(f"<code>{esc(k)}</code>", f"<code>{esc(v)}</code>")
                                        for k, v in (p.get("checksums") or {}).items()])
    stages = _table(("stage", "status", "command (run in this folder)"),
                    [(esc(s["name"]), f'<span class="{esc(s["status"])}">{esc(s["status"])}</span>'
                      + (f': {esc(s["error"])}' if s.get("error") else ""),
                      f'<code>{esc(s.get("command", ""))}</code>') for s in doc["stages"]])
    return "<h2 id='provenance'>6. Provenance</h2>" + versions + files + "<h3>Stages</h3>" + stages


def render_flight_page(doc: dict, figures: dict) -> str:
    """The flight's page from its report.json document and figures ({name: SVG text})."""
    title = f'payloadctl report: {doc["name"]}'
    failed = [s for s in doc["stages"] if s["status"] == "failed"]
    summary = (f'<p class="failed">{len(failed)} stage(s) failed: ' + esc(", ".join(s["name"] for s in failed)) + "</p>"
               if failed else '<p class="ok">Every stage ran.</p>')
    nav = " &middot; ".join(f'<a href="#{a}">{t}</a>' for a, t in (
        ("flight", "flight"), ("flight-itself", "flight itself"), ("whitebox", "white box"),
        ("identification", "identification"), ("controller", "controller"), ("provenance", "provenance")))
    body = (f"<h1>{esc(title)}</h1><p>{nav}</p>" + summary + _summary(doc) + _flight(doc) + _flight_itself(doc, figures)
            + _whitebox(doc, figures) + _identification(doc, figures) + _controller(doc, figures) + _provenance(doc))
    return _document(title, body)


def render_index(docs: list[dict]) -> str:
    """The fleet page: one row per flight (FLEET_COLUMNS), linking each flight's page."""
    head = ("flight", *[h for h, _, _ in FLEET_COLUMNS], "failed stages")
    rows = []
    for d in docs:
        cells = [f'<a href="{esc(d["name"])}/report.html">{esc(d["name"])}</a>']
        for _, key, fmt in FLEET_COLUMNS:
            value = dig(d, key)
            cells.append("&ndash;" if value is None else
                         f'<span class="n" data-flight="{esc(d["name"])}" data-key="{esc(key)}">{esc(fmt.format(value))}</span>')
        cells.append(esc(", ".join(s["name"] for s in d["stages"] if s["status"] == "failed") or "none"))
        rows.append(cells)
    return _document("payloadctl report: fleet", "<h1>Fleet</h1>" + _table(head, rows))


def _document(title: str, body: str) -> str:
    return ("<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\">"
            "<meta name=\"viewport\" content=\"width=device-width, initial-scale=1\">"
            f"<title>{esc(title)}</title><style>{CSS}</style></head><body>{body}</body></html>\n")
