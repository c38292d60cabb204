"""--codegen: OSQP's generated C solver plus the C runner, built with gcc, gives the Python
runner's first command to 1e-9."""

from __future__ import annotations

import shutil
import subprocess

import numpy as np
import pytest

from payloadctl.control.limits import VehicleLimits
from payloadctl.errors import DataError
from payloadctl.store import codegen
from payloadctl.runner import Runner

from mpc_helpers import controller_document

pytestmark = pytest.mark.skipif(shutil.which("gcc") is None, reason="gcc is not installed")

#: vehicle limits tighter than the test file's own bounds (3 m/s^2, 20 m/s^3)
TIGHT = VehicleLimits(speed_mps=2.0, accel_mps2=0.5, jerk_mps3=4.0)


@pytest.fixture(scope="module")
def ramp_runner(tmp_path_factory):
    """(Python runner, folder of the built C runner) of a file with a reference ramp (export-mpc's
    default, 0.8 m/s^2 here) and the TIGHT vehicle limits: one gcc build for the tests below."""
    doc, _ = controller_document(length=0.7)
    assert doc["reference"]["acceleration_mps2"] == 0.8
    runner = Runner(doc, limits=TIGHT)
    folder = tmp_path_factory.mktemp("codegen") / "c"
    codegen.emit(runner, folder)
    build = subprocess.run(["sh", str(folder / "build.sh")], capture_output=True, text=True)
    assert build.returncode == 0, build.stderr
    return runner, folder


def test_c_runner_matches_python_runner(tmp_path):
    doc, _ = controller_document(length=0.7, reference_accel=None)  # the reference held over the horizon
    runner = Runner(doc)
    command = codegen.emit(runner, tmp_path / "c")
    build = subprocess.run(["sh", str(tmp_path / "c" / "build.sh")], capture_output=True, text=True)
    assert build.returncode == 0, build.stderr
    assert command[0] == "gcc" and "cmake" not in " ".join(command)
    rng = np.random.default_rng(1)
    cases = [(c["state"], c["reference"], c["previous_input"]) for c in doc["self_tests"]]
    cases.append((list(rng.standard_normal(runner.A.shape[0]) * 0.05), [1.7], [0.3]))
    for state, ref, prev in cases:
        text = " ".join(repr(float(v)) for v in list(state) + list(ref) + list(prev))
        out = subprocess.run([str(tmp_path / "c" / codegen.BINARY)], input=text, capture_output=True, text=True)
        assert out.returncode == 0, out.stderr
        runner.solver.warm_start(x=np.zeros(runner.qp.hessian.shape[0]), y=np.zeros(runner.qp.A.shape[0]))
        python = runner.solve(state, ref, prev)
        assert float(out.stdout) == pytest.approx(python[0], abs=1e-9)


def test_c_runner_ramps_the_reference_like_the_python_runner(ramp_runner):
    """A file with a reference ramp: the C runner's first QP solve tracks the generator's ramp
    from the state's velocity toward the reference, as the Python runner's does, to 1e-9; the
    held reference would command another acceleration."""
    runner, folder = ramp_runner
    assert "#define PC_REF_ACCEL 0.8" in (folder / "controller_data.h").read_text()
    rng = np.random.default_rng(2)
    for speed, ref in ((0.0, 2.0), (1.5, -1.0), (0.3, 0.35)):
        state = rng.standard_normal(runner.A.shape[0]) * 0.02
        state[0] = speed  # the white-box state [vn, swing_n, swing_n_rate, d]
        prev = [0.2]
        text = " ".join(repr(float(v)) for v in list(state) + [ref] + prev)
        out = subprocess.run([str(folder / codegen.BINARY)], input=text, capture_output=True, text=True)
        assert out.returncode == 0, out.stderr
        runner.reset()
        runner.state = state
        runner.solver.warm_start(x=np.zeros(runner.qp.hessian.shape[0]), y=np.zeros(runner.qp.A.shape[0]))
        trajectory = runner.trajectory([ref])
        assert trajectory[0, 0] == pytest.approx(speed + np.clip(ref - speed, -0.8 * runner.ts, 0.8 * runner.ts))
        python = runner.solve(state, trajectory, prev)
        assert float(out.stdout) == pytest.approx(python[0], abs=1e-9)
        runner.solver.warm_start(x=np.zeros(runner.qp.hessian.shape[0]), y=np.zeros(runner.qp.A.shape[0]))
        held = runner.solve(state, [ref], prev)
        if abs(ref - speed) > 1.0:
            assert abs(held[0] - python[0]) > 0.01  # the ramp matters (1e-9 agreement against this)


#: payloadctl_tick's codes (runner.c) for the Python runner's refusals, by their message
CODES = {"QP solver failed": 1, "implausible measurement": 2, "non-finite measurement": 2, "reference": 3}


def test_c_tick_applies_the_vehicle_limits_like_the_python_runner(ramp_runner):
    """Closed loop on the file's own model (40 ticks of 30 ms, reference steps of +-1.8 m/s)
    with vehicle limits tighter than the file's bounds: the C runner's payloadctl_tick gives the
    Python runner's tick command for command to 1e-9, bounded by the vehicle's acceleration and
    jerk (the file's 3 m/s^2 and 20 m/s^3 would allow more), and refuses what the Python runner
    refuses, with the same code: a NaN measurement, a swing beyond pi rad, a reference beyond
    the vehicle's 2 m/s; a refused tick holds the last command and changes nothing."""
    runner, folder = ramp_runner
    runner.reset()
    runner.mpc.cold_start()
    A, B, C = runner.A, runner.B, runner.C
    x = np.zeros(A.shape[0])
    bad = {12: ("vn", np.nan), 13: ("swing_n", 4.0), 14: ("vn_sp", 2.5)}
    rows, want = [], []
    for k in range(40):
        y = dict(zip(runner.outputs, C @ x))
        y["vn_sp"] = 1.8 if k < 20 else -1.8
        name, value = bad.get(k, (None, None))
        if name:
            y[name] = value
        rows.append([y[n] for n in runner.outputs + runner.references])
        try:
            want.append((0, *runner.tick([y[n] for n in runner.outputs], [y["vn_sp"]])))
        except DataError as exc:  # refused: the runner keeps its last command
            want.append((next(c for m, c in CODES.items() if exc.message.startswith(m)), *runner.last_command))
        x = A @ x + B @ (runner.last_command - runner.u_bar)
    text = "\n".join(" ".join(repr(float(v)) for v in row) for row in rows)
    out = subprocess.run([str(folder / codegen.BINARY), "--ticks"], input=text, capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    got = [tuple(float(v) for v in line.split()) for line in out.stdout.splitlines()]
    assert [int(g[0]) for g in got] == [w[0] for w in want]
    assert [w[0] for w in want] == [0] * 12 + [2, 2, 3] + [0] * 25
    np.testing.assert_allclose([g[1:] for g in got], [w[1:] for w in want], rtol=0, atol=1e-9)
    u = np.array([w[1] for w in want])
    steps = np.abs(np.diff(np.concatenate([runner.u_bar, u])))
    assert np.max(np.abs(u)) == pytest.approx(TIGHT.accel_mps2)  # the vehicle's bound binds, not the file's 3
    assert np.max(steps) == pytest.approx(TIGHT.jerk_mps3 * runner.ts)  # and its jerk, not the file's 20 m/s^3
