"""The swing angle without a swing sensor (payloadctl.whitebox.swing_estimate, estimate-swing):
real Honeybee flights with attitude (../shared; skipped where absent), a simulated flight against
the simulator's true swing (single and double pendulum), ingest without a sensor, --replace, and
the runner's hook."""

import numpy as np
import pytest

from conftest import FIXTURES, EXAMPLES, real_flight, run_cli
from payloadctl.logs import read_log
from payloadctl.profile import Profile
from payloadctl.store.flight import read_flight, write_flight
from payloadctl.whitebox import mass as wm
from payloadctl.whitebox import swing_estimate as se

TS = 0.03
V, Q = ["vn", "ve", "vd"], ["qw", "qx", "qy", "qz"]


def signals(flight):
    d = flight.data
    return d[V].to_numpy(), d[Q].to_numpy()


def no_sensor_profile():
    import tomllib

    doc = tomllib.loads((EXAMPLES / "honeybee.toml").read_text())
    doc["swing_sensor"] = {"source": "none"}
    return Profile.from_dict(doc)


def both(flight, model):
    """(offline, causal) comparisons per axis against the flight's measured swing."""
    v, q = signals(flight)
    measured = flight.data[["swing_n", "swing_e"]].to_numpy()
    offline = se.compare_axes(se.estimate_swing(v, q, TS, model).swing, measured, TS)
    causal = se.compare_axes(se.estimate_swing(v, q, TS, model, causal=True).swing, measured, TS)
    return offline, causal


def hover_samples(flight):
    """estimate-mass's default hover samples (the first 10 s and manoeuvres dropped)."""
    d = flight.data
    return wm.hover_samples(d.time.to_numpy(), d.hover_thrust.to_numpy(), d[["an_sp", "ae_sp", "ad_sp"]].to_numpy())


def hover_mass(flight, reference, thr_mdl_fac=0.0):
    """The product's hover-thrust mass estimate [kg] (estimate-mass's defaults, thrust-curve factor f)."""
    ref = wm.reference_hover_thrust(hover_samples(reference))
    return wm.estimate_payload_mass(hover_samples(flight), 0.796, ref, thr_mdl_fac).payload_mass_kg


def assert_meets(comparison, offline: bool):
    for axis, c in comparison.items():
        if c["measured_rms_deg"] > 2.0:
            assert c["correlation"] >= (0.95 if offline else 0.93), (axis, c)
            assert abs(c["lag_s"]) <= (0.06 if offline else 0.12), (axis, c)


@pytest.mark.real
def test_l1_mp02_joint_fit_recovers_the_mass_and_the_swing():
    flight = read_log(real_flight("l1.0-mp0.2-w0.5") / "processed.csv", fmt="thesis-csv")  # attitude from the sibling export
    v, q = signals(flight)
    model = se.fit_swing_model(v, q, TS)
    assert model.joint_fit["converged"]
    assert model.ratio * 0.796 == pytest.approx(0.2, abs=0.05)  # truth 0.2 kg; linear hover thrust says 0.173
    assert "hover_thrust" in flight.names  # the sibling hover_thrust_estimate export
    assert model.length_m == pytest.approx(1.0, abs=0.1)
    offline, causal = both(flight, model)
    assert_meets(offline, True)
    assert_meets(causal, False)
    assert 0.7 <= offline["n"]["gain"] <= 1.45 and 0.7 <= causal["n"]["gain"] <= 1.45
    assert offline["n"]["rms_error_deg"] < 1.5


@pytest.mark.real
def test_log124_and_noload_with_the_calibrated_hover_thrust_mass():
    profile = Profile.from_dict(__import__("tomllib").loads((EXAMPLES / "honeybee.toml").read_text()))
    # the velocity-controlled spans (what --segment auto kept before it kept the climbs and descents too):
    # the numbers below were measured on them
    flight = read_log(next(real_flight("dp-l0.5-0.62-w0.5-random").glob("*.ulg")), profile, start=293.692, end=338.161)
    noload = read_log(next(real_flight("noload-w0.5").glob("*.ulg")), profile, start=696.786, end=756.368)
    # neither ULog logs battery_status, so estimate-mass cannot compensate the flat-battery reference
    assert "battery_v" not in flight.names and "battery_v" not in noload.names
    assert noload.meta["px4_parameters"]["MC_BAT_SCALE_EN"] == 0  # nor did PX4 scale the thrust by it
    v, q = signals(flight)
    assert not se.fit_swing_model(v, q, TS).joint_fit["converged"]  # a double pendulum flown by hand
    # the thrust curve calibrated once on another flight with a known payload (estimate-mass
    # --calibrate-known-mass 0.2 on l1.0-mp0.2-w0.5, whose processed.csv brings its hover-thrust export)
    calibration = read_log(real_flight("l1.0-mp0.2-w0.5") / "processed.csv", fmt="thesis-csv")
    ref = wm.reference_hover_thrust(hover_samples(noload))
    fac = wm.calibrate_thrust_curve(hover_samples(calibration), 0.796, ref, 0.2)
    assert fac == pytest.approx(0.348, abs=0.01)
    mp = hover_mass(flight, noload, fac)
    assert mp == pytest.approx(0.247, abs=0.01)  # 0.3 kg hung; linear thrust says 0.213
    offline, causal = both(flight, se.fit_swing_model(v, q, TS, ratio=mp / 0.796))
    assert_meets(offline, True)
    assert_meets(causal, False)
    assert all(0.7 <= c["gain"] <= 1.45 for c in offline.values()), offline  # 1.39 / 1.40
    # with the linear thrust curve the swing comes out 1.55-1.6x too large
    linear, _ = both(flight, se.fit_swing_model(v, q, TS, ratio=hover_mass(flight, noload) / 0.796))
    assert all(1.5 < c["gain"] < 1.7 for c in linear.values()), linear
    # no load: the hover-thrust mass is not significantly positive, and the joint fit does not converge
    assert hover_mass(noload, noload, fac) == pytest.approx(0.0, abs=0.02)
    v0, q0 = signals(noload)
    assert not se.fit_swing_model(v0, q0, TS).joint_fit["converged"]


@pytest.fixture(scope="module")
def simulated():
    from payloadctl.sim.schedule import random_step_schedule
    from payloadctl.sim.simulator import SimParams, simulate

    result = simulate(SimParams(length=1.0, mass=0.2), random_step_schedule(150.0, seed=4), duration=150.0, seed=4)
    return result, result.to_flight(TS)


def test_simulated_offline_and_causal_against_the_true_swing(simulated):
    result, flight = simulated
    sig = result.truth["signals"]
    true = np.interp(flight.data.time.to_numpy(), sig["time"], sig["swing_n"])
    v, q = signals(flight)
    model = se.fit_swing_model(v, q, TS)
    assert model.joint_fit["converged"] and model.ratio == pytest.approx(0.2 / 0.796, rel=0.15)
    assert model.length_m == pytest.approx(1.0, abs=0.1)
    offline = se.compare_axes(se.estimate_swing(v, q, TS, model).swing, np.stack([true, true], 1), TS)["n"]
    causal = se.compare_axes(se.estimate_swing(v, q, TS, model, causal=True).swing, np.stack([true, true], 1), TS)["n"]
    assert offline["correlation"] > 0.97 and abs(offline["lag_s"]) < 0.03 and 0.8 < offline["gain"] < 1.25
    assert causal["correlation"] > 0.95 and abs(causal["lag_s"]) < 0.06 and 0.8 < causal["gain"] < 1.25


def test_observer_uses_only_past_samples(simulated):
    _, flight = simulated
    v, q = signals(flight)
    model = se.fit_swing_model(v, q, TS)
    full = se.SwingObserver(model.to_dict(), TS).run(v, q)
    half = se.SwingObserver(model.to_dict(), TS).run(v[:2000], q[:2000])
    np.testing.assert_array_equal(full[:2000], half)


def test_ingest_without_a_swing_sensor_and_estimate_swing_replace(tmp_path, simulated):
    profile = no_sensor_profile()
    log = FIXTURES / "single-l1.0-mp0.2.ulg"
    flight = read_log(log, profile)
    assert "swing_n" not in flight.names and set(Q) <= set(flight.names)
    report = __import__("payloadctl.logs", fromlist=["inspect_log"]).inspect_log(log, profile)
    assert report["swing_sensor"] == "none (profile)" and report["estimate_swing"]["missing"] == []
    assert "swing_n" not in report["missing_required"]
    # --replace on a table with a measured swing: the estimate becomes swing_n, the measurement is kept
    _, sim = simulated
    write_flight(tmp_path / "f.parquet", sim)
    out = run_cli("estimate-swing", tmp_path / "f.parquet", "-o", tmp_path / "e.parquet", "--replace", "--json").json()
    assert out["comparison"]["n"]["correlation"] > 0.9 and out["estimator"]["replaced"]
    replaced = read_flight(tmp_path / "e.parquet")
    assert replaced.meta["history"][-1]["stage"] == "estimate-swing" and replaced.meta["history"][-1]["params"]["replace"]
    np.testing.assert_array_equal(replaced.column("swing_n", "t"), replaced.column("swing_n_est", "t"))
    np.testing.assert_array_equal(replaced.column("swing_n_measured", "t"), sim.data.swing_n.to_numpy())
    # a second run compares against the kept measurement, not the earlier estimate
    again = run_cli("estimate-swing", tmp_path / "e.parquet", "-o", tmp_path / "e2.parquet", "--json").json()
    assert again["comparison"]["n"] == out["comparison"]["n"]
    # no payload: a zero estimate; no attitude: a one-line error
    zero = run_cli("estimate-swing", tmp_path / "f.parquet", "-o", tmp_path / "z.parquet", "--mass-ratio", "0", "--json").json()
    assert zero["estimate_rms_deg"] == [0.0, 0.0]
    bare = sim.data.drop(columns=Q)
    write_flight(tmp_path / "b.parquet", type(sim)(bare, sim.meta))
    r = run_cli("estimate-swing", tmp_path / "b.parquet", "-o", tmp_path / "x.parquet", check=3)
    assert r.code == 3 and "qw" in r.stderr and not (tmp_path / "x.parquet").exists()


def test_runner_estimates_the_swing_when_the_controller_says_so():
    from mpc_helpers import controller_document
    from payloadctl.runner import Runner
    from payloadctl.store.controller import seal

    doc, _ = controller_document()
    params = {"ratio": 0.25, "drag": 0.1, "length_m": 1.0, "zeta": 0.02, "noise_rad": 0.02, "process_rad_s": 0.1}
    estimating = seal({**doc, "swing_source": "estimate", "swing_estimator": params})
    sensor, estimate = Runner(doc), Runner(estimating)
    assert sensor.swing is None and estimate.swing is not None
    tick = {"vn": 0.3, "ve": 0.0, "vd": 0.0, "qw": 0.999, "qx": 0.0, "qy": -0.03, "qz": 0.0, "vn_sp": 1.0, "ve_sp": 0.0}
    a = estimate.command({**tick, "swing_n": 0.2, "swing_e": 0.0})
    b = Runner(estimating).command({**tick, "swing_n": -0.2, "swing_e": 0.0})
    assert a == b  # the measured swing is ignored
    assert sensor.command({**tick, "swing_n": 0.2, "swing_e": 0.0}) != Runner(doc).command({**tick, "swing_n": -0.2, "swing_e": 0.0})
    observer = se.SwingObserver(params, doc["ts"])
    assert estimate.swing.gain == pytest.approx(observer.gain)
    with pytest.raises(Exception, match="swing_estimator"):
        Runner(seal({**doc, "swing_source": "estimate"}))


def test_simulated_double_pendulum_joint_fit_misses_the_mass_and_hover_thrust_does_not():
    from payloadctl.sim.schedule import random_step_schedule
    from payloadctl.sim.simulator import SimParams, simulate

    params = SimParams(payload="double", length=0.5, mass=0.2, length2=0.62, mass2=0.1)
    result = simulate(params, random_step_schedule(150.0, seed=5), duration=150.0, seed=5)
    flight = result.to_flight(TS)
    v, q = signals(flight)
    true_ratio = 0.3 / 0.796
    joint = se.fit_swing_model(v, q, TS)
    # it converges, on the wrong ratio: the upper link does not follow a single pendulum
    assert joint.joint_fit["converged"] and joint.ratio < 0.7 * true_ratio
    mp = wm.estimate_payload_mass(hover_samples(flight), 0.796, result.truth["hover_thrust_noload"]).payload_mass_kg
    assert mp == pytest.approx(0.3, abs=0.01)
    sig = result.truth["signals"]
    true = np.interp(flight.data.time.to_numpy(), sig["time"], sig["swing_n"])
    model = se.fit_swing_model(v, q, TS, ratio=mp / 0.796)
    for causal in (False, True):
        c = se.compare_axes(se.estimate_swing(v, q, TS, model, causal=causal).swing, np.stack([true, true], 1), TS)["n"]
        assert c["correlation"] > 0.95 and abs(c["lag_s"]) < 0.03 and 0.9 < c["gain"] < 1.1, (causal, c)


def test_estimate_swing_takes_the_profile(tmp_path, simulated):
    """Issue 21: --profile like the other analysis commands; its vehicle mass makes the mass
    estimate's payload the mass ratio."""
    from conftest import EXAMPLES
    from payloadctl.store.estimates import write_mass_estimate

    _, sim = simulated
    write_flight(tmp_path / "f.parquet", sim)
    write_mass_estimate(tmp_path / "m.json", {"payload_mass_kg": 0.2, "std_kg": 0.01, "vehicle_mass_kg": 0.796})
    heavy = tmp_path / "heavy.toml"
    heavy.write_text((EXAMPLES / "honeybee.toml").read_text().replace("mass_kg = 0.796", "mass_kg = 1.0"))
    assert heavy.read_text() != (EXAMPLES / "honeybee.toml").read_text()
    for profile, ratio in [(EXAMPLES / "honeybee.toml", 0.2 / 0.796), (heavy, 0.2)]:
        run_cli("estimate-swing", tmp_path / "f.parquet", "--profile", profile, "--mass-estimate", tmp_path / "m.json",
                "-o", tmp_path / "e.parquet")
        params = read_flight(tmp_path / "e.parquet").meta["history"][-1]["params"]
        assert params["mass_ratio"] == pytest.approx(ratio)
