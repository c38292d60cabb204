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
    doc, _ = controller_document(length=0.7)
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
        runner.solver.warm_start(x=np.zeros(runner.qp.P.shape[0]), y=np.zeros(runner.qp.A.shape[0]))
        python = runner.solve(state, ref, prev)
        assert float(out.stdout) == pytest.approx(python[0], abs=1e-9)
