"""Shared test helpers: the ../shared reference folder (skipped where absent) and a CLI runner."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SHARED = Path(os.environ.get("PAYLOADCTL_SHARED", ROOT.parent / "shared"))
REAL_FLIGHTS = SHARED / "real-flights"
REFERENCE = SHARED / "reference"
FIXTURES = ROOT / "fixtures"
EXAMPLES = ROOT / "examples"


def real_flight(name: str) -> Path:
    """The folder of a real flight in ../shared, or skip the test where ../shared is absent."""
    folder = REAL_FLIGHTS / name
    if not folder.is_dir():
        pytest.skip(f"{folder} is absent (../shared is not beside this clone)")
    return folder


def reference_file(name: str) -> Path:
    path = REFERENCE / name
    if not path.is_file():
        pytest.skip(f"{path} is absent (../shared is not beside this clone)")
    return path


class CliResult:
    def __init__(self, proc: subprocess.CompletedProcess):
        self.code = proc.returncode
        self.stdout = proc.stdout
        self.stderr = proc.stderr

    def json(self):
        return json.loads(self.stdout)


def run_cli(*args, check: bool | int = True, cwd=None) -> CliResult:
    """Run `payloadctl ARGS` in a subprocess, as a user would; check the exit code (True means 0)."""
    proc = subprocess.run(
        [sys.executable, "-m", "payloadctl", *map(str, args)],
        capture_output=True,
        text=True,
        cwd=cwd,
        env={**os.environ, "COLUMNS": "120"},
    )
    result = CliResult(proc)
    expected = 0 if check is True else check
    if check is not False and result.code != expected:
        raise AssertionError(
            f"payloadctl {' '.join(map(str, args))} exited {result.code}, expected {expected}\n"
            f"stdout:\n{result.stdout}\nstderr:\n{result.stderr}"
        )
    return result


def run_cli_here(*args, check: bool | int = True, cwd=None) -> CliResult:
    """`payloadctl ARGS` in this process, through the entry point's own `main` (exit code, stdout
    and stderr as a subprocess gives them): for the many refusals that end before any work,
    where a subprocess's start (numba, numpy, the command's imports) would be nearly all the time."""
    import contextlib
    import io

    from payloadctl.cli import main

    out, err = io.StringIO(), io.StringIO()
    here = os.getcwd()
    os.chdir(cwd or here)
    try:
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
            try:
                main([str(a) for a in args])
                code = 0
            except SystemExit as exc:
                code = exc.code if isinstance(exc.code, int) else (0 if exc.code is None else 1)
    finally:
        os.chdir(here)
    result = CliResult(subprocess.CompletedProcess(args, code, out.getvalue(), err.getvalue()))
    expected = 0 if check is True else check
    if check is not False and result.code != expected:
        raise AssertionError(f"payloadctl {' '.join(map(str, args))} exited {result.code}, expected {expected}\n"
                             f"stdout:\n{result.stdout}\nstderr:\n{result.stderr}")
    return result


@pytest.fixture
def cli():
    return run_cli
