"""export-mpc as a user runs it: identified model files (refusing unstable ones), the white-box
path with its LQR gain, the default horizon, --codegen, and clean errors."""

from __future__ import annotations

import json

import numpy as np
import pytest

from payloadctl.store.controller import read_controller

from mpc_helpers import cart_pendulum


@pytest.fixture
def cli():
    """`payloadctl ARGS` through the entry point's main in this process (conftest.run_cli_here)."""
    from conftest import run_cli_here

    return run_cli_here


@pytest.fixture(scope="module")
def model_file(tmp_path_factory):
    """A DMDc model of a short simulated flight (l = 1 m), through the store's own writer."""
    from payloadctl.models.fitting import identify
    from payloadctl.sim import SimParams, random_step_schedule, simulate
    from payloadctl.smoothing import smooth_flight
    from payloadctl.store.model import write_model

    folder = tmp_path_factory.mktemp("model")
    result = simulate(SimParams(length=1.0), random_step_schedule(200, seed=3), 200, seed=3)
    model = identify(smooth_flight(result.to_flight(0.03)), "dmdc", 10, 10)
    path = folder / "model.json"
    write_model(path, model)
    return path


def test_export_from_a_model_file(cli, model_file, tmp_path):
    out = tmp_path / "controller.json"
    summary = cli("export-mpc", model_file, "-o", out, "--json").json()
    assert 55 <= summary["horizon"] <= 66  # one swing period of l = 1 m at ts = 0.03 s (1.79 s)
    assert summary["swing_period_s"] == pytest.approx(1.79, rel=0.05)
    doc = read_controller(out)
    # the default control model: the structured pendulum on both axes, fitted to the identified one
    assert doc["model"]["layout"] == "state" and doc["model"]["states"][:4] == ["vn", "an", "swing_n", "swing_n_rate"]
    assert [s["name"] for s in doc["signals"]["inputs"]] == ["an_sp", "ae_sp"]
    fit = doc["provenance"]["structured_fit"]
    assert fit[0] == fit[1] and fit[0]["omega_rad_s"] == pytest.approx(2 * np.pi / 1.79, rel=0.05)
    assert doc["reference"] == {"kind": "ramp", "acceleration_mps2": 0.8}
    assert doc["provenance"]["model_sha256"] and doc["provenance"]["osqp_version"]
    u_bar = json.loads(model_file.read_text())["u_bar"]
    assert doc["u_bar"] == u_bar + [0.0]  # added back to every command, sec. 4.6.6; east: the disturbance state's job
    plain = tmp_path / "identified.json"
    cli("export-mpc", model_file, "-o", plain, "--control-model", "identified", "--reference-accel", "none")
    identified = read_controller(plain)
    assert identified["model"]["layout"] == "delay" and identified["model"]["delays"] == 10
    assert identified["u_bar"] == u_bar and identified["reference"] is None
    again = tmp_path / "again.json"
    cli("export-mpc", model_file, "-o", again)
    assert again.read_bytes() == out.read_bytes()  # deterministic for Make
    short = cli("export-mpc", model_file, "-o", tmp_path / "short.json", "--horizon", "20")
    assert "shorter than half the swing period" in " ".join(short.stderr.split())


@pytest.fixture
def estimates(tmp_path):
    """White-box estimate files of the 1 m, 0.2 kg plant: (mass, length) paths."""
    from payloadctl.store.estimates import write_length_estimate, write_mass_estimate

    write_mass_estimate(tmp_path / "mass.json", {"payload_mass_kg": 0.2, "std_kg": 0.01, "vehicle_mass_kg": 0.796})
    write_length_estimate(tmp_path / "length.json", {
        "cable_length_m": 1.0, "effective_length_m": 1.0, "damping_per_s": 0.02, "method": "fft",
        "peaks_hz": [0.557], "vehicle_mass_kg": 0.796, "payload_mass_kg": 0.2})
    return tmp_path / "mass.json", tmp_path / "length.json"


def test_unstable_model_is_refused_or_replaced_by_the_white_box(cli, model_file, tmp_path, estimates):
    """Issue 21: an unstable model gives no controller; the error names the white-box fallback
    (not --stabilise), which the estimates then build, saying why; --stabilise is never silent."""
    doc = json.loads(model_file.read_text())
    A = np.asarray(doc["A"])
    A[:2] *= 1.02  # the fitted rows (the delay rows below stay the exact shift)
    doc["A"] = A.tolist()
    from payloadctl.canonical import checksum

    doc["checksum"]["value"] = checksum(doc)  # a model fitted this way, not a corrupt file
    bad = tmp_path / "unstable.json"
    bad.write_text(json.dumps(doc, sort_keys=True, indent=2) + "\n")
    out = tmp_path / "c.json"
    result = cli("export-mpc", bad, "-o", out, check=3)
    assert f"payloadctl: error: {bad}:" in result.stderr and "unstable" in result.stderr
    assert "--mass-estimate and --length-estimate" in result.stderr and "--stabilise" not in result.stderr
    assert not out.exists()
    mass, length = estimates
    wrong = tmp_path / "wrong-length.json"
    wrong.write_text(length.read_text().replace('"cable_length_m": 1.0', '"cable_length_m": -1.0').replace(
        '"effective_length_m": 1.0', '"effective_length_m": -1.0'))
    result = cli("export-mpc", bad, "-o", out, "--mass-estimate", mass, "--length-estimate", wrong, check=3)
    assert "unstable" in result.stderr and "the white-box fallback is not possible either" in result.stderr
    summary = cli("export-mpc", bad, "-o", out, "--mass-estimate", mass, "--length-estimate", length, "--json").json()
    assert summary["built_on"]["model"] == "whitebox" and "unstable" in summary["built_on"]["reason"]
    assert summary["lqr_gain"] is not None and summary["swing_period_s"] == pytest.approx(1.79, rel=0.02)  # 2 pi sqrt(l / (g (1 + mp / mq)))
    assert read_controller(out)["provenance"]["built_on"] == summary["built_on"]
    out.unlink()
    # projected onto the unit circle, the scaled model's pendulum is off its own swing mode: refused
    result = cli("export-mpc", bad, "-o", out, "--stabilise", check=3)
    assert "is not the model's own dominant swing mode" in result.stderr and not out.exists()
    summary = cli("export-mpc", bad, "-o", out, "--stabilise", "--control-model", "identified", "--json").json()
    assert summary["spectral_radius"] <= 1.0 + 1e-9 and summary["built_on"]["model"] == "identified"
    assert any("--stabilise projected" in w for w in summary["warnings"])


def test_a_good_model_is_kept_beside_the_estimates(cli, model_file, tmp_path, estimates):
    """The fallback only where it is needed: a stable single model with a pendulum fit builds the controller."""
    mass, length = estimates
    summary = cli("export-mpc", model_file, "-o", tmp_path / "c.json", "--mass-estimate", mass,
                  "--length-estimate", length, "--json").json()
    assert summary["built_on"] == {"model": "identified", "reason": "the model file's single model (q = 10, p = 10)"}


def test_whitebox_export_with_lqr(cli, tmp_path, estimates):
    out = tmp_path / "wb.json"
    summary = cli("export-mpc", "--whitebox", "--mass-estimate", estimates[0], "--length-estimate",
                  estimates[1], "-o", out, "--json").json()
    assert summary["horizon"] == 60 and summary["states"] == 4  # [vn, swing, rate] + input disturbance
    K = np.asarray(summary["lqr_gain"])
    A, B = cart_pendulum(1.0)
    assert K.shape == (1, 3)
    assert max(abs(np.linalg.eigvals(A - B @ K))) < 1.0  # the LQR gain stabilises the nominal plant
    assert read_controller(out)["provenance"]["length_m"] == 1.0


def test_usage_errors(cli, model_file, tmp_path):
    assert cli("export-mpc", "-o", tmp_path / "x.json", check=2).code == 2
    result = cli("export-mpc", model_file, "-o", tmp_path / "x.json", "--weights", "swingg=3", check=2)
    assert "unknown weight 'swingg'" in result.stderr
    result = cli("export-mpc", tmp_path / "missing.json", "-o", tmp_path / "x.json", check=3)
    assert "missing.json: file not found" in result.stderr


def test_codegen_bakes_in_the_profiles_vehicle_limits(cli, tmp_path, estimates):
    """export-mpc --codegen --profile: the C runner gets the profile's [limits] (as run-controller
    applies them); --profile without --codegen is a usage error naming the option that fixes it."""
    from pathlib import Path

    profile = tmp_path / "tight.toml"
    honeybee = Path(__file__).resolve().parents[1] / "examples" / "honeybee.toml"
    profile.write_text(honeybee.read_text() + "\n[limits]\nspeed_mps = 2.5\naccel_mps2 = 1.25\njerk_mps3 = 40.0\n")
    args = ["export-mpc", "--whitebox", "--mass-estimate", estimates[0], "--length-estimate", estimates[1]]
    summary = cli(*args, "-o", tmp_path / "c.json", "--codegen", tmp_path / "gen", "--profile", profile, "--json").json()
    assert summary["codegen_vehicle_limits"] == {"speed_mps": 2.5, "accel_mps2": 1.25, "jerk_mps3": 40.0}
    header = (tmp_path / "gen" / "controller_data.h").read_text()
    for define in ("PC_VEHICLE_SPEED 2.5", "PC_VEHICLE_ACCEL 1.25", f"PC_VEHICLE_JERK_STEP {40.0 * summary['ts']!r}"):
        assert f"#define {define}\n" in header
    result = cli(*args, "-o", tmp_path / "d.json", "--profile", profile, check=2)
    assert "--codegen" in result.stderr and not (tmp_path / "d.json").exists()
