"""--codegen: OSQP's generated C solver plus the C runner, built with gcc, gives the Python
runner's first command to 1e-9."""

from __future__ import annotations

import shutil
import subprocess

import numpy as np
import pytest

from payloadctl.store import codegen
from payloadctl.runner import Runner

from mpc_helpers import controller_document

pytestmark = pytest.mark.skipif(shutil.which("gcc") is None, reason="gcc is not installed")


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


def test_c_runner_ramps_the_reference_like_the_python_runner(tmp_path):
    """A file with a reference ramp (export-mpc's default, 0.8 m/s^2 here): the C runner's first
    tick tracks the generator's ramp from the state's velocity toward the reference, as the
    Python runner's does, to 1e-9; the held reference would command another acceleration."""
    doc, _ = controller_document(length=0.7)
    assert doc["reference"]["acceleration_mps2"] == 0.8
    runner = Runner(doc)
    codegen.emit(runner, tmp_path / "c")
    assert "#define PC_REF_ACCEL 0.8" in (tmp_path / "c" / "controller_data.h").read_text()
    build = subprocess.run(["sh", str(tmp_path / "c" / "build.sh")], capture_output=True, text=True)
    assert build.returncode == 0, build.stderr
    rng = np.random.default_rng(2)
    for speed, ref in ((0.0, 2.0), (1.5, -1.0), (0.3, 0.35)):
        state = rng.standard_normal(runner.A.shape[0]) * 0.02
        state[0] = speed  # the white-box state [vn, swing_n, swing_n_rate, d]
        prev = [0.2]
        text = " ".join(repr(float(v)) for v in list(state) + [ref] + prev)
        out = subprocess.run([str(tmp_path / "c" / codegen.BINARY)], input=text, capture_output=True, text=True)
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
