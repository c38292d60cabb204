"""In-flight identification (issue 26): the recursive delay regression and the PID-to-MPC handover."""

from __future__ import annotations

import math

import numpy as np
import pytest

from payloadctl.models.recursive import RecursiveDMDc, rls_update, rls_update_reference


def _system(n=600, seed=0):
    """A lightly damped two-output, one-input system with an input offset (a pendulum on a cart, roughly)."""
    rng = np.random.default_rng(seed)
    u = np.repeat(rng.normal(size=n // 10), 10)[:, None] + 0.3
    y = np.zeros((n, 2))
    for k in range(2, n):
        y[k, 0] = 0.95 * y[k - 1, 0] + 0.03 * (u[k - 1, 0] - 0.3) - 0.02 * y[k - 1, 1]
        y[k, 1] = 1.9 * y[k - 1, 1] - 0.97 * y[k - 2, 1] - 0.01 * (u[k - 1, 0] - 0.3)
    return y + 1e-4 * rng.normal(size=y.shape), u


def _batch_ridge(y, u, q, delta):
    """The batch ridge regression of y_{k+1} on [y_k; ...; y_{k-q+1}; u_k; 1] (what RLS with lambda 1 solves)."""
    rows = [np.concatenate([y[k - j] for j in range(q)] + [u[k], [1.0]]) for k in range(q - 1, len(y) - 1)]
    phi, target = np.array(rows), y[q:]
    return np.linalg.solve(phi.T @ phi + delta * np.eye(phi.shape[1]), phi.T @ target)


@pytest.mark.parametrize("compiled", [True, False])
def test_recursive_matches_batch_least_squares(compiled):
    y, u = _system()
    q = 3
    rls = RecursiveDMDc(q, forgetting=1.0, initial_covariance=1e3, compiled=compiled)
    for k in range(len(y)):
        rls.update(y[k], u[k])
    coefficients = _batch_ridge(y, u, q, 1e-3)
    assert rls.updates == len(y) - q
    np.testing.assert_allclose(rls.coefficients, coefficients, rtol=1e-6, atol=1e-8)
    model = rls.model()
    # the model's true dynamics and offset: the swing's double pole at |z| = sqrt(0.97)
    assert model.A.shape == (6, 6) and model.u_bar == pytest.approx([0.3], abs=0.02)
    assert np.max(np.abs(np.linalg.eigvals(model.A))) == pytest.approx(math.sqrt(0.97), abs=2e-3)


def test_compiled_update_is_the_reference():
    rng = np.random.default_rng(3)
    m, ny = 9, 2
    a = rng.normal(size=(m, m))
    P0, theta0 = a @ a.T + np.eye(m), rng.normal(size=(m, ny))
    phi, target = rng.normal(size=m), rng.normal(size=ny)
    P1, t1 = P0.copy(), theta0.copy()
    P2, t2 = P0.copy(), theta0.copy()
    rls_update_reference(t1, P1, phi, target, 0.99)
    rls_update(t2, P2, phi, target, 0.99, np.zeros((2, m)))
    assert not np.allclose(t1, theta0)
    np.testing.assert_allclose(t2, t1, rtol=1e-12)
    np.testing.assert_allclose(P2, P1, rtol=1e-12)


def test_identify_in_flight_engages_beats_the_pid_and_swaps_after_a_payload_change():
    """From take-off on a 1 m pendulum: the PID flies, identifications agree by 29.5 s, the MPC engages
    at a small swing and damps it to well under the PID's over the same span (same seed and noise).
    No probe while the payload stays (no dither: the change detection watches the pendulum's laws).
    The cable is lengthened to 2 m at 34 s, setpoint steps from 36 s on: the monitor sees the
    pendulum's frequency fall, a probe starts (a dither on the MPC's command, its 10 s identified by
    the recursive fit) and finds the 2 m pendulum, and its controller replaces the 1 m one within
    29 s, the MPC flying throughout."""
    import dataclasses

    from payloadctl.control.inflight import HandoverSettings, fly_identifying, span_report
    from payloadctl.runner import Runner
    from payloadctl.sim import Schedule, SimParams, simulate

    # random_step_schedule(60, seed=1)'s first two steps, then steps after the change
    params = SimParams(length=1.0)
    schedule = Schedule.steps([(2.0, 1.105), (21.06, -1.414), (36.0, 1.5), (41.0, -1.0), (46.0, 1.0)])
    longer = dataclasses.replace(params, length=2.0)
    change = (34.0, longer)
    result, hook = fly_identifying(params, schedule, 63, Runner, seed=1, settings=HandoverSettings(),
                                   payload_change=change)
    report = span_report(result, simulate(params, schedule, 63, seed=1, payload_change=change), hook)
    events = hook.handover.events
    kinds = [e["event"] for e in events]
    assert kinds.count("engage") == 1 and "disengage" not in kinds
    engage = next(e for e in events if e["event"] == "engage")
    passed = [e for e in events if e["event"] == "identification" and e["passed"]]
    assert passed and passed[0]["t_s"] <= engage["t_s"] <= 34.0
    assert abs(passed[0]["swing_mode"]["omega"] / params.swing_frequency - 1) < 0.05
    # logged with it: the swing-law monitor's estimate under the PID (k = g m_p / m_q = 2.46)
    assert abs(passed[0]["monitor"]["k_mps2_rad"] / (9.80665 * params.mass / params.vehicle_mass) - 1) < 0.15
    assert report["before"]["ratio"] == pytest.approx(1.0)  # the PID flew alone until then
    probes = [e for e in events if e["event"] == "identification" and e["kind"] == "watch"]
    detected = next(e for e in events if e["event"] == "change")
    assert 34.0 < detected["t_s"] and all(p["data_end_s"] - p["data_s"] >= 34.0 for p in probes)  # none before
    assert detected["monitor"]["omega_pendulum"] < 0.9 * detected["baseline"]["omega_pendulum"]
    swap = next(e for e in events if e["event"] == "swap")
    probe = events[events.index(swap) - 1]
    assert probe["kind"] == "watch" and abs(probe["swing_mode"]["omega"] / longer.swing_frequency - 1) < 0.05
    assert 34.0 < swap["t_s"] <= 63.0 and kinds.count("swap") == 1
    assert report["after"]["ratio"] < 0.6 and report["after_change"]["ratio"] < 0.8


def test_recursive_identification_for_control_from_ten_seconds_of_pid_flight():
    """identify_for_control's recursive method on 10 s of a 2 m pendulum's PID flight: a controller
    whose swing mode is within 3 % of the pendulum's, agreeing with the fit's own snapshot."""
    from payloadctl.control.inflight import identify_for_control
    from payloadctl.sim import SimParams, random_step_schedule, simulate

    params = SimParams(length=2.0)
    flight = simulate(params, random_step_schedule(40, seed=2), 40, seed=2).to_flight(0.03)
    start = float(flight.column("time")[0])
    design, checks = identify_for_control(flight.cut(start + 30, start + 40), method="recursive", previous_modes=[])
    assert checks["passed"] and design is not None, checks["checks"]
    assert checks["model"] == {"delays": 20, "rank": 40}
    assert abs(checks["swing_mode"]["omega"] / params.swing_frequency - 1) < 0.03
    assert [c["check"] for c in checks["checks"]] == ["search", "guard", "consistent"]


def test_payload_change_mid_flight_changes_the_swing_frequency():
    """simulate's payload_change: the cable lengthened from 1 to 2 m at 20 s swings at the new
    pendulum's frequency from then on (zero crossings), the PID flying throughout."""
    import dataclasses

    from payloadctl.sim import Schedule, SimParams, simulate

    params = SimParams(length=1.0, initial_swing=(0.15, 0.0, 0.0, 0.0), sensor_noise_std=0.0)
    longer = dataclasses.replace(params, length=2.0)
    r = simulate(params, Schedule.steps([]), 40.0, seed=0, payload_change=(20.0, longer))
    short, long_ = (simulate(p, Schedule.steps([]), 40.0, seed=0) for p in (params, longer))
    t = r.truth["signals"]["time"] - r.truth["signals"]["time"][0]

    def omega(result, first, last):
        s = (t >= first) & (t < last)
        swing = result.truth["signals"]["swing_n"][s]
        up = np.flatnonzero((swing[:-1] < 0) & (swing[1:] >= 0))
        return 2 * math.pi / np.mean(np.diff(t[s][up]))

    before = t < 20.0
    np.testing.assert_allclose(r.truth["signals"]["swing_n"][before], short.truth["signals"]["swing_n"][before], atol=1e-9)
    assert omega(r, 22, 40) == pytest.approx(omega(long_, 2, 40), rel=0.02)
    assert omega(r, 22, 40) < 0.8 * omega(short, 2, 40)
    assert r.truth["payload_change"]["params"]["length"] == 2.0


def test_inflight_options_are_checked_before_any_work(tmp_path):
    from conftest import run_cli

    out = tmp_path / "f.parquet"
    for args, says in ((["--engage-below", "4"], "need --identify-in-flight"),
                       (["--change-at", "30"], "--change-at takes --change-length"),
                       (["--probe-every", "20"], "--probe-every needs --identify-in-flight"),
                       (["--identify-in-flight", "--mavlink", "udp:127.0.0.1:0", "--engage-below", "4"],
                        "run-controller --identify-in-flight")):
        r = run_cli("simulate", "-o", out, "--duration", "20", *args, check=2)
        assert says in r.stderr and "Traceback" not in r.stderr
    assert not out.exists()


def test_the_unconstrained_shortcut_is_the_qp_optimum(tmp_path):
    """The solver's unconstrained_shortcut (the in-flight controllers' tick): where no bound binds, or
    input bounds alone, its command is the QP's optimum (OSQP run to 1e-9 from a cold start), taken
    without OSQP (0 iterations); where a rate or swing bound binds OSQP solves, and both still agree."""
    from mpc_helpers import controller_document

    from payloadctl.runner import Runner

    tight = {"eps_abs": 1e-9, "eps_rel": 1e-9, "max_iter": 100000}
    fast = Runner(controller_document(length=0.7, solver={**tight, "unconstrained_shortcut": True})[0])
    exact = Runner(controller_document(length=0.7, solver=tight)[0])
    assert fast.mpc.unconstrained_shortcut and not exact.mpc.unconstrained_shortcut
    rng = np.random.default_rng(4)
    iterations = []
    for k in range(24):
        state = rng.standard_normal(fast.A.shape[0]) * (0.02 if k % 2 else 0.5)
        reference, previous = [rng.uniform(-1, 1)], [rng.uniform(-0.5, 0.5)]
        got = fast.solve(state, reference, previous)
        iterations.append(fast.iterations)
        exact.mpc.cold_start()
        np.testing.assert_allclose(got, exact.solve(state, reference, previous), atol=1e-6)
    shortcut = sum(i == 0 for i in iterations)
    assert 6 <= shortcut <= len(iterations) - 6  # both paths taken
    # where input bounds alone bind (no swing bound, a loose rate bound), the active sets solve every tick
    loose = {"accel_limit": 1.0, "rate_limit": 400.0, "swing_limit_deg": None}
    fast = Runner(controller_document(length=0.7, bounds=loose, solver={**tight, "unconstrained_shortcut": True})[0])
    exact = Runner(controller_document(length=0.7, bounds=loose, solver=tight)[0])
    saturated = 0
    for k in range(24):
        state = rng.standard_normal(fast.A.shape[0]) * (0.02 if k % 3 == 0 else 0.5)
        reference, previous = [rng.uniform(-1, 1)], [rng.uniform(-0.5, 0.5)]
        got = fast.solve(state, reference, previous)
        assert fast.iterations == 0
        exact.mpc.cold_start()
        np.testing.assert_allclose(got, exact.solve(state, reference, previous), atol=1e-6)
        saturated += bool(np.isclose(abs(got[0]), 1.0))
    assert saturated >= 6
    from payloadctl.errors import SettingError
    from payloadctl.store import codegen

    with pytest.raises(SettingError, match="unconstrained_shortcut has no C counterpart"):
        codegen.emit(fast, tmp_path / "c")
    assert not (tmp_path / "c").exists()


def test_swing_law_monitor_recovers_the_pendulum_under_feedback():
    """SwingLawMonitor on the structured pendulum (control.structured's axis: lag tau, mode w, damping
    z, coupling k) flown in closed loop (the command a function of velocity and swing, plus steps of
    the reference): its swing mode w and coupling k within 3 % of the model's; after a swap to a 2 m
    cable's (w, k) its estimate follows on 20 s of the new one (w within 3 %, k 8 %)."""
    from payloadctl.control.structured import axis_matrices
    from payloadctl.models.recursive import SwingLawMonitor

    ts, tau = 0.03, 0.06

    def fly(monitor, w, k, seconds, seed):
        A, B, C = axis_matrices(tau, w, 0.02, k, ts)
        rng = np.random.default_rng(seed)
        x, reference = np.zeros(4), 0.0
        for j in range(int(seconds / ts)):
            if j % 200 == 0:
                reference = rng.uniform(-2, 2)
            v, theta = C @ x
            u = float(np.clip(1.2 * (reference - v) + 4.0 * theta, -3, 3))  # a swing-damping feedback
            monitor.update(theta, u, v)
            x = A @ x + B[:, 0] * u
        return monitor.estimate()

    monitor = SwingLawMonitor(ts, tau)
    est = fly(monitor, 3.5, 2.46, 40, 0)
    assert est["evidence_s"] > 2.0
    assert est["omega"] == pytest.approx(3.5, rel=0.03) and est["k_mps2_rad"] == pytest.approx(2.46, rel=0.03)
    monitor.reset()
    est = fly(monitor, 2.48, 2.46, 20, 1)
    assert est["omega"] == pytest.approx(2.48, rel=0.03) and est["k_mps2_rad"] == pytest.approx(2.46, rel=0.08)
    assert est["omega_pendulum"] == pytest.approx(2.48 / math.sqrt(1 + 2.46 / 9.80665), rel=0.03)
