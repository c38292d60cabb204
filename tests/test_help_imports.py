"""`--help` imports nothing heavy (issue 23, regression 2): each command imports its libraries when it runs."""

import subprocess
import sys

import pytest

HEAVY = {"scipy", "pandas", "pyarrow", "numba", "llvmlite", "matplotlib", "osqp", "pymavlink", "cryptography",
         "pydantic", "dask", "threadpoolctl"}
PROBE = """
import sys
from payloadctl.cli import main
try:
    main({args!r})
except SystemExit:
    pass
print(",".join(sorted({{m.split(".")[0] for m in sys.modules}})), file=sys.stderr)
"""


def loaded_by(*args) -> set:
    proc = subprocess.run([sys.executable, "-c", PROBE.format(args=list(args))], capture_output=True, text=True,
                          check=True)
    assert proc.stdout.startswith("Usage: payloadctl")
    return set(proc.stderr.strip().splitlines()[-1].split(","))


@pytest.mark.parametrize("args, allowed", [(["--help"], {"numpy"}), (["search", "--help"], set()),
                                           (["export-mpc", "--help"], {"numpy"})])
def test_help_imports_nothing_heavy(args, allowed):
    """The root help imports every command module (numpy for the smoothers' and white box's names,
    export-mpc's for the offboard link's signal names)."""
    assert loaded_by(*args) & (HEAVY | {"numpy"}) <= allowed
