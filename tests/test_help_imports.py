"""`--help` imports nothing heavy (issue 23, regression 2): each command imports its libraries when it runs."""

import subprocess
import sys

import pytest

from payloadctl.cli import COMMANDS

HEAVY = {"scipy", "pandas", "pyarrow", "numba", "llvmlite", "matplotlib", "osqp", "pymavlink", "cryptography",
         "pydantic", "dask", "threadpoolctl"}
PROBE = """
import sys
from payloadctl.cli import main
try:
    main({args!r})
except SystemExit:
    pass
print(",".join(sorted({{m.split(".")[0] for m in sys.modules}} | {{m for m in sys.modules if m.startswith("payloadctl.cli.")}})),
      file=sys.stderr)
"""


def loaded_by(*args) -> set:
    proc = subprocess.run([sys.executable, "-c", PROBE.format(args=list(args))], capture_output=True, text=True,
                          check=True)
    assert proc.stdout.startswith("Usage: payloadctl")
    return set(proc.stderr.strip().splitlines()[-1].split(","))


@pytest.mark.parametrize("command", [None, *COMMANDS])
def test_help_imports_nothing_heavy(command):
    """The root help imports no command module (app.LazyCommands lists them from a table); a
    command's help imports its own module only, and nothing heavy."""
    args = ["--help"] if command is None else [command, "--help"]
    loaded = loaded_by(*args)
    assert not loaded & (HEAVY | {"numpy"})
    if command is None:
        assert not {m for m in loaded if m.startswith("payloadctl.cli.") and m.rsplit(".", 1)[1] in COMMANDS.values()}


def test_the_search_kernels_load_scipys_cython_lapack_without_the_scipy_linalg_package():
    """models.eigen binds dgeev from SciPy's Cython LAPACK and numba imports its Cython BLAS when it
    sets up: both are loaded on their own (the scipy.linalg package costs 0.2 s of imports the
    search never uses), and a later import of scipy.linalg finds the same modules."""
    import json

    probe = ("import json, sys, numpy as np\n"
             "from payloadctl.models.search import warm_up\n"
             "from payloadctl.models.eigen import largest_magnitude\n"
             "warm_up('dmdc')\n"
             "loaded = [m in sys.modules for m in ('scipy.linalg', 'scipy.linalg.cython_lapack', 'scipy.linalg.cython_blas')]\n"
             "lapack = sys.modules['scipy.linalg.cython_lapack']\n"
             "import scipy.linalg\n"
             "from scipy.linalg import cython_lapack\n"
             "rotation = np.array([[0.0, 2.0], [-2.0, 0.0]])\n"
             "print(json.dumps([loaded, cython_lapack is lapack, largest_magnitude(rotation),\n"
             "                  float(np.max(np.abs(scipy.linalg.eigvals(rotation))))]))\n")
    out = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, check=True).stdout
    loaded, same, compiled, scipy_radius = json.loads(out.splitlines()[-1])
    assert loaded == [False, True, True] and same
    assert compiled == pytest.approx(2.0, rel=1e-15) and scipy_radius == pytest.approx(2.0, rel=1e-15)
