"""`payloadctl report`: the bundled example end to end (every stage, the page in a real headless
browser, numbers equal to report.json's), a failing stage shown on the page, the verdict's rules."""

from __future__ import annotations

import html
import json
import os
import re
import shutil
from pathlib import Path

import pytest

from conftest import EXAMPLES, FIXTURES, ROOT, run_cli

CHROMIUM_ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
                 "--disable-component-update", "--disable-sync", "--no-first-run"]


def chromium() -> str | None:
    for name in ("chromium", "chromium-browser"):
        found = shutil.which(name)
        if found:
            return found
    return "/usr/bin/chromium" if Path("/usr/bin/chromium").exists() else None


@pytest.fixture(scope="module")
def example_report(tmp_path_factory):
    """The bundled example's report (every stage with its defaults; about a minute)."""
    out = tmp_path_factory.mktemp("report")
    r = run_cli("report", EXAMPLES / "flight-l1.0-mp0.2.ulg", "--profile", EXAMPLES / "honeybee.toml",
                "--reference", FIXTURES / "noload.ulg", "--known-mass", "0.2", "-o", out, "--json")
    folder = out / "flight-l1.0-mp0.2"
    return r.json(), folder, json.loads((folder / "report.json").read_text())


@pytest.mark.slow
def commands_of(doc: dict) -> dict:
    """{stage: the single command that rebuilt its artefact} of a report.json."""
    return {s["name"]: s["command"] for s in doc["stages"]}


def test_the_example_report_runs_every_stage_and_recovers_the_payload(example_report):
    summary, folder, doc = example_report
    assert [s["name"] for s in doc["stages"] if s["status"] != "ok"] == []
    for name in ("flight.parquet", "noload.parquet", "mass.json", "length.json", "smooth.parquet", "search.parquet",
                 "model.json", "prediction.parquet", "controller.json", "shaper.json", "closed-loop.parquet",
                 "disturbance.parquet", "report.html"):
        assert (folder / name).is_file(), name
    assert not [p for p in folder.iterdir() if p.name.startswith(".")]  # no temporary file left
    w = doc["whitebox"]
    assert abs(w["payload_mass_kg"] - 0.2) < 0.02 and abs(w["cable_length_m"] - 1.0) < 0.05
    # the page's mass and length are the white-box commands' own outputs
    mass = json.loads((folder / "mass.json").read_text())
    length = json.loads((folder / "length.json").read_text())
    assert w["payload_mass_kg"] == mass["payload_mass_kg"] and w["cable_length_m"] == length["cable_length_m"]
    # a 1 m pendulum under a 0.8 kg vehicle swings at about 0.56 Hz (eq. 4.3)
    assert abs(doc["identification"]["swing_modes"]["identified"]["frequency_hz"] - 0.56) < 0.05
    ident = doc["identification"]
    assert 0 < ident["test_nmae"] < 0.1 and 0 < ident["baseline"]["test_nmae"] < 1
    # the baseline is scored as the pick is: with the pick's online input-disturbance estimate
    assert ident["baseline"]["online_offset"] is True
    v = doc["controller"]["verdict"]
    assert v["decision"] in ("fly the MPC", "fly the ZVD shaper", "fly the ZV shaper", "do not fly") or (
        v["decision"].startswith("fly the MPC with --reference-accel "))
    assert v["file"] is None or (folder / v["file"]).is_file()  # the file to fly is in the folder
    assert summary["flights"][0]["verdict"] == doc["controller"]["verdict"]["decision"]
    # the MPC says what it is built on; the white-box estimates are offered as export-mpc's fallback
    built = json.loads((folder / "controller.json").read_text())["provenance"]["built_on"]
    assert doc["controller"]["built_on"] == built and built["model"] in ("identified", "whitebox")
    assert "--mass-estimate mass.json --length-estimate length.json" in commands_of(doc)["export-mpc"]
    # the swing-vs-rise curve: an export-mpc variant per --reference-accel, flown on the steps stage's schedule
    curve = doc["controller"]["reference_accel_curve"]
    assert [(p["controller"], p["reference_accel_mps2"]) for p in curve] == [
        ("mpc", 0.4), ("mpc", 0.8), ("mpc", 1.6), ("zv", None), ("zvd", None)]
    assert doc["controller"]["reference_accel_mps2"] == 0.8
    steps = doc["controller"]["steps"]["ratio"]
    by_name = {(p["controller"], p["reference_accel_mps2"]): p for p in curve}
    for point, name in ((by_name["mpc", 0.8], "mpc"), (by_name["zv", None], "zv"), (by_name["zvd", None], "zvd")):
        assert point["swing_rms_ratio"] == pytest.approx(steps[name]["swing_rms_rad"], rel=1e-9)
        assert point["rise_ratio"] == pytest.approx(steps[name]["rise_time_s"], rel=1e-9)
    for accel in (0.4, 1.6):
        assert f"--reference-accel {accel:g} -o controller-accel{accel:g}.json" in commands_of(doc)[f"export-mpc accel {accel:g}"]
        variant = json.loads((folder / f"controller-accel{accel:g}.json").read_text())
        assert variant["reference"]["acceleration_mps2"] == accel
        flown = json.loads((folder / f"closed-loop-accel{accel:g}.json").read_text())["closed_loop"]["mpc"]
        pid = json.loads((folder / "closed-loop.json").read_text())["closed_loop"]["pid"]
        assert by_name["mpc", accel]["swing_rms_ratio"] == pytest.approx(flown["swing_rms_rad"] / pid["swing_rms_rad"])
    # a gentler ramp rises more slowly (the knob's direction)
    assert by_name["mpc", 0.4]["rise_ratio"] > by_name["mpc", 0.8]["rise_ratio"] > by_name["mpc", 1.6]["rise_ratio"]
    # the provenance lists the command that rebuilds each artefact, runnable in the flight's folder
    commands = {s["name"]: s["command"] for s in doc["stages"]}
    assert commands["smooth"] == "payloadctl smooth flight.parquet -o smooth.parquet"
    assert (folder / "report.html").stat().st_size < 5e6


def _browser_check(page_path: Path, doc: dict, screenshot: Path):
    pytest.importorskip("playwright.sync_api")
    exe = chromium()
    if exe is None:
        pytest.skip("no chromium on this machine (apt-get install chromium)")
    from playwright.sync_api import sync_playwright

    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=exe, args=CHROMIUM_ARGS)
        context = browser.new_context(offline=True, viewport={"width": 1000, "height": 1300})
        page = context.new_page()
        errors, requests = [], []
        page.on("console", lambda m: errors.append(m.text) if m.type == "error" else None)
        page.on("pageerror", lambda e: errors.append(str(e)))
        page.on("request", lambda r: requests.append(r.url))
        page.goto(page_path.resolve().as_uri())
        page.wait_for_load_state("load")
        figures = page.eval_on_selector_all("figure[data-figure]", """els => els.map(f => {
            const svg = f.querySelector('svg'); const box = svg.getBoundingClientRect();
            const longest = Math.max(0, ...[...svg.querySelectorAll('path')].map(p => (p.getAttribute('d') || '').length));
            const images = [...svg.querySelectorAll('image')].filter(i => i.getBoundingClientRect().width > 50).length;
            return {name: f.dataset.figure, width: box.width, height: box.height, longest, images}; })""")
        numbers = page.eval_on_selector_all("[data-key]", "els => els.map(e => [e.dataset.key, e.textContent.trim()])")
        page.screenshot(path=str(screenshot))
        phone = context.new_page()
        phone.set_viewport_size({"width": 390, "height": 844})
        phone.goto(page_path.resolve().as_uri())
        overflow = phone.evaluate("document.documentElement.scrollWidth - window.innerWidth")
        browser.close()
    assert errors == []
    assert all(u.startswith("file://") for u in requests), requests
    return figures, numbers, overflow


@pytest.mark.slow
def test_the_page_in_a_headless_browser(example_report, tmp_path):
    """Opened from file:// with the network off: no console error, every figure drawn with data,
    every number shown equal to report.json's, readable on a phone's width; a screenshot saved."""
    from payloadctl.report.content import dig

    _, folder, doc = example_report
    shot = tmp_path / "report.png"
    figures, numbers, overflow = _browser_check(folder / "report.html", doc, shot)
    names = {f["name"] for f in figures}
    assert names >= {"trajectory", "velocity", "hover_thrust", "swing", "length_fit", "landscape", "rollouts", "modes",
                     "steps", "disturbance", "reference_accel"}
    for f in figures:
        assert f["width"] > 200 and f["height"] > 100, f
        assert f["longest"] > 150 or f["images"] >= 1, f  # a drawn line of several points (an axis frame is ~30 characters), or the landscape's raster
    assert len(numbers) > 30
    shown = {key for key, _ in numbers}
    curve = doc["controller"]["reference_accel_curve"]
    assert {f"controller.reference_accel_curve.{i}.{k}" for i in range(len(curve)) for k in ("swing_rms_ratio", "rise_ratio")} <= shown
    for key, text in numbers:
        value = dig(doc, key)
        if isinstance(value, str):
            assert text == value, key
            continue
        decimals = len(text.split(".")[1]) if "." in text else 0
        assert abs(float(text) - value) <= 0.5 * 10 ** -decimals + 1e-12, (key, text, value)
    assert overflow <= 1
    assert shot.stat().st_size > 20_000
    if os.environ.get("PAYLOADCTL_UPDATE_SCREENSHOT"):
        shutil.copy(shot, ROOT / "docs" / "report.png")


def flight_job(log: Path, folder: Path, **options) -> dict:
    """`report.run_flight`'s job for `log` into `folder` (the one `payloadctl report` builds)."""
    return {"log": str(log), "profile": str(EXAMPLES / "honeybee.toml"), "reference": None, "known_mass": None,
            "format": None, "reuse": False, "folder": str(folder), "name": folder.name, **options}


def no_stage_pool(workers):
    raise AssertionError(f"a stage pool of {workers} workers was started")


def test_a_failing_stage_is_shown_on_the_page_and_exits_3(tmp_path, monkeypatch):
    """The 30 s no-load flight has no payload: the stages that need one fail, what needs them is
    skipped, the rest stands, the page names each failed stage with its one-line error.
    Run twice into two folders, with the default -j (this machine's cores: a stage pool where there
    are two) and as -j 1 (one process: no stage pool): every file byte-identical (no time stamp,
    no absolute path, no trace of the processes)."""
    from payloadctl.cli import report

    r = run_cli("report", FIXTURES / "noload.ulg", "--profile", EXAMPLES / "honeybee.toml", "-o", tmp_path / "a", check=3)
    monkeypatch.setattr(report, "stage_pool", no_stage_pool)
    (tmp_path / "b").mkdir()
    report.run_flight(flight_job(FIXTURES / "noload.ulg", tmp_path / "b" / "noload", stage_workers=1))
    folder = tmp_path / "a" / "noload"
    files = sorted(p.name for p in folder.iterdir())
    assert files == sorted(p.name for p in (tmp_path / "b" / "noload").iterdir())
    for name in files:
        assert (folder / name).read_bytes() == (tmp_path / "b" / "noload" / name).read_bytes(), name
    doc = json.loads((folder / "report.json").read_text())
    status = {s["name"]: s["status"] for s in doc["stages"]}
    failed = [s for s in doc["stages"] if s["status"] == "failed"]
    assert status["ingest"] == "ok" and status["smooth"] == "ok" and failed  # a flight without a payload
    for s in failed:
        assert "\n" not in s["error"] and s["error"] in html.unescape((folder / "report.html").read_text())
        assert f"{s['name']} failed: {s['error']}" in r.stderr
    assert "Traceback" not in r.stderr
    skipped = [s for s in doc["stages"] if s["status"] == "skipped"]
    assert all(s["error"].startswith("needs ") or s["name"] == "ingest reference" for s in skipped)
    assert not [p for p in folder.iterdir() if p.name.startswith(".")]


def test_a_make_rerun_keeps_every_stage_and_starts_no_stage_pool(example_report, tmp_path, monkeypatch):
    """`report --reuse` over a finished report (make's re-run, -j 2): every stage kept (no artefact
    rewritten), and the closed-loop stages' worker pool never started (nothing to run)."""
    from payloadctl.cli import report

    _, folder, doc = example_report
    copy = tmp_path / folder.name  # as deep as the fixture's folder: the same relative paths in the commands
    shutil.copytree(folder, copy)  # with the modification times (make's rule)
    kept = {p.name: p.stat().st_mtime_ns for p in copy.iterdir() if p.name not in ("report.json", "report.html")}
    monkeypatch.setattr(report, "stage_pool", no_stage_pool)
    rerun = report.run_flight(flight_job(EXAMPLES / "flight-l1.0-mp0.2.ulg", copy, reference=str(FIXTURES / "noload.ulg"),
                                         known_mass=0.2, reuse=True, stage_workers=2))
    assert {s["status"] for s in rerun["stages"] if s["command"]} == {"reused"}
    assert [s["name"] for s in rerun["stages"]] == [s["name"] for s in doc["stages"]]
    assert {p.name: p.stat().st_mtime_ns for p in copy.iterdir() if p.name in kept} == kept
    assert (copy / "report.html").stat().st_mtime_ns > max(kept.values())
    # the reused stages' warnings are the page's as before (the first run's were its stages' own)
    stage_warnings = [w for w in doc["flight"]["warnings"] if w.split(": ", 1)[0] in {s["name"] for s in doc["stages"]}]
    assert stage_warnings and rerun["flight"]["warnings"] == doc["flight"]["warnings"]


def test_usage_errors_name_the_option(tmp_path):
    r = run_cli("report", EXAMPLES / "flight-l1.0-mp0.2.ulg", "--profile", EXAMPLES / "honeybee.toml",
                "--known-mass", "-1", "-o", tmp_path, check=2)
    assert "--known-mass" in r.stderr
    r = run_cli("report", tmp_path / "absent.ulg", "--profile", EXAMPLES / "honeybee.toml", "-o", tmp_path, check=3)
    assert "absent.ulg" in r.stderr and not list(tmp_path.iterdir())


def _loop(ratios: dict) -> dict:
    return {"ratio": {name: {"swing_rms_rad": s, "rise_time_s": r} for name, (s, r) in ratios.items()}}


def test_the_verdict_follows_its_stated_thresholds():
    from payloadctl.report.content import THRESHOLDS, verdict

    calm = _loop({"mpc": (0.9, 1.0), "zvd": (0.9, 1.0)})
    good_mpc = _loop({"mpc": (0.3, 1.5), "zvd": (0.5, 1.6), "zv": (0.6, 1.3)})
    disturbance = _loop({"mpc": (0.5, 1.0), "zvd": (1.0, 1.0), "zv": (1.0, 1.0)})
    assert verdict(good_mpc, disturbance, 0.03, 0.04)["decision"] == "fly the MPC"
    # the model no better than the ARX baseline: the MPC is not flown, the shaper is
    assert verdict(good_mpc, disturbance, 0.05, 0.04)["decision"] == "fly the ZVD shaper"
    # too slow a rise for the MPC
    slow = _loop({"mpc": (0.3, THRESHOLDS["rise_ratio_max"] + 0.1), "zvd": (0.5, 1.6)})
    v = verdict(slow, disturbance, 0.03, 0.04)
    assert v["decision"] == "fly the ZVD shaper" and any("mpc: rise_ratio" in r for r in v["reasons"])
    # the default --reference-accel too slow, a faster point of the curve passes with less swing than ZVD: that point
    curve = [{"controller": "mpc", "reference_accel_mps2": 0.8, "swing_rms_ratio": 0.3, "rise_ratio": 2.1},
             {"controller": "mpc", "reference_accel_mps2": 1.6, "swing_rms_ratio": 0.45, "rise_ratio": 1.5},
             {"controller": "mpc", "reference_accel_mps2": 3.2, "swing_rms_ratio": 0.8, "rise_ratio": 1.2}]
    v = verdict(slow, disturbance, 0.03, 0.04, curve, 0.8)
    assert v["decision"] == "fly the MPC with --reference-accel 1.6" and v["reference_accel_mps2"] == 1.6
    # ...but not where that point swings more than the passing shaper, nor where the model loses to ARX
    assert verdict(slow, disturbance, 0.03, 0.04, [dict(curve[1], swing_rms_ratio=0.55)], 0.8)["decision"] == "fly the ZVD shaper"
    assert verdict(slow, disturbance, 0.05, 0.04, curve, 0.8)["decision"] == "fly the ZVD shaper"
    assert verdict(calm, disturbance, 0.03, 0.04)["decision"] == "do not fly"
    assert verdict(None, None, None, None)["decision"] == "do not fly"


def test_the_fleet_index_has_a_row_per_flight_with_its_numbers():
    from payloadctl.report.page import render_index

    def doc(name, mass, verdict, failed=()):
        return {"name": name, "stages": [{"name": s, "status": "failed"} for s in failed],
                "whitebox": {"payload_mass_kg": mass, "cable_length_m": 1.0,
                             "swing_mode": {"frequency_hz": 0.55, "damping_ratio": 0.02}},
                "identification": {"test_nmae": 0.03, "baseline": {"test_nmae": 0.04}},
                "controller": {"verdict": {"decision": verdict}}}

    page = render_index([doc("a", 0.2, "fly the MPC"), doc("b", 0.1, "do not fly", ["search"])])
    rows = re.findall(r"<tr>(.*?)</tr>", page)
    assert len(rows) == 3  # heading and two flights
    assert 'href="a/report.html"' in rows[1] and 'data-flight="a" data-key="whitebox.payload_mass_kg">0.200<' in rows[1]
    assert "do not fly" in rows[2] and "search" in rows[2] and "fly the MPC" in rows[1]
    assert "<script" not in page and "http" not in page


@pytest.mark.slow
def test_a_dask_scheduler_gives_the_same_pages_and_index_as_worker_processes(tmp_path):
    """--scheduler ADDRESS (a LocalCluster started here) and -j 2 write the same bytes, index.html
    included; the index opens offline in the browser, a row per flight with report.json's numbers,
    each link reaching that flight's page. Two 30 s fixture flights without --reference (the mass,
    so the plant and its simulations, fail fast: the test stays lean)."""
    distributed = pytest.importorskip("dask.distributed")
    pytest.importorskip("playwright.sync_api")
    from payloadctl.report.content import dig

    flights = ["--profile", EXAMPLES / "honeybee.toml", FIXTURES / "noload.ulg", FIXTURES / "single-l0.5-mp0.2-ne.ulg"]
    run_cli("report", *flights, "-o", tmp_path / "processes", "-j", "2", check=3)
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None,
                                  silence_logs=40) as cluster:
        run_cli("report", *flights, "-o", tmp_path / "dask", "--scheduler", cluster.scheduler_address, check=3)
    files = sorted(p.relative_to(tmp_path / "dask") for p in (tmp_path / "dask").rglob("*") if p.is_file())
    assert files == sorted(p.relative_to(tmp_path / "processes") for p in (tmp_path / "processes").rglob("*") if p.is_file())
    assert Path("index.html") in files and Path("noload/report.html") in files
    for name in files:
        assert (tmp_path / "dask" / name).read_bytes() == (tmp_path / "processes" / name).read_bytes(), name
    exe = chromium()
    if exe is None:
        pytest.skip("no chromium on this machine (apt-get install chromium)")
    from playwright.sync_api import sync_playwright

    docs = {n: json.loads((tmp_path / "dask" / n / "report.json").read_text()) for n in ("noload", "single-l0.5-mp0.2-ne")}
    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=exe, args=CHROMIUM_ARGS)
        page = browser.new_context(offline=True).new_page()
        errors = []
        page.on("console", lambda m: errors.append(m.text) if m.type == "error" else None)
        page.on("pageerror", lambda e: errors.append(str(e)))
        page.goto((tmp_path / "dask" / "index.html").as_uri())
        links = page.eval_on_selector_all("td a", "els => els.map(a => a.textContent)")
        cells = page.eval_on_selector_all("[data-flight]", "els => els.map(e => [e.dataset.flight, e.dataset.key, e.textContent])")
        page.click("text=single-l0.5-mp0.2-ne")
        page.wait_for_load_state("load")
        reached, figures = page.url, len(page.query_selector_all("figure[data-figure] svg"))
        browser.close()
    assert errors == [] and links == list(docs)
    assert cells and {f for f, _, _ in cells} == set(docs)
    for flight, key, text in cells:
        value = dig(docs[flight], key)
        if isinstance(value, str):
            assert text == value, (flight, key)
            continue
        decimals = len(text.split(".")[1]) if "." in text else 0
        assert abs(float(text) - value) <= 0.5 * 10 ** -decimals + 1e-12, (flight, key, text)
    assert reached.endswith("/single-l0.5-mp0.2-ne/report.html") and figures >= 3
