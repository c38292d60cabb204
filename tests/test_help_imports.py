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


def test_a_search_and_its_default_pick_import_neither_numba_nor_scipy():
    """The search's kernels, the refinements of its default pick and its model's scores are the compiled
    library (models.native, ctypes) and numpy: a search process pays no numba start-up (about 1 s: its
    typing registries, its cache) and no scipy import."""
    from pathlib import Path

    probe = ("import sys\n"
             f"sys.path.insert(0, {str(Path(__file__).parent)!r})\n"
             "from test_search import delay_system_flight, spec\n"
             "from payloadctl.models.search import RankRange, Search, run\n"
             "flight = delay_system_flight(100.0, seed=3)\n"
             "result = run([flight], ['f'], spec('dmdc', delays=range(2, 6), ranks=RankRange(2, 8), train=(30.0,)))\n"
             "pick = Search(result, [flight]).select('auto')\n"
             "assert pick.model is not None\n"
             "print(sorted(m for m in sys.modules if m.split('.')[0] in ('numba', 'llvmlite', 'scipy')))\n")
    out = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, check=True).stdout
    assert out.splitlines()[-1] == "[]"


def test_a_command_s_unset_and_plain_options_skip_typer_s_pydantic_coercion(tmp_path):
    """Options left unset, defaults of their own type, strs and paths are passed on without typer's
    pydantic adapters (cli._plain_coercion: 0.12 s a search); a value that needs converting (an int
    given as text) still gets typer's own coercion and its usage error."""
    probe = ("import sys\n"
             "from payloadctl.cli import main\n"
             "try:\n"
             "    main(sys.argv[1:])\n"
             "except SystemExit as exc:\n"
             "    print('exit', exc.code, 'pydantic' in sys.modules)\n")
    import typer

    from payloadctl.cli import TYPER_COERCION_VERSION

    if not typer.__version__.startswith(TYPER_COERCION_VERSION):
        pytest.skip(f"typer {typer.__version__}: its own coercion (the shortcut is for {TYPER_COERCION_VERSION}x)")
    missing = tmp_path / "absent.parquet"

    def probe_run(*extra):
        proc = subprocess.run([sys.executable, "-c", probe, "search", str(missing), "--method", "dmdc",
                               "--delays", "2:4", "-o", str(tmp_path / "s.parquet"), *extra],
                              capture_output=True, text=True)
        return proc.stdout.splitlines()[-1], proc.stderr

    status, err = probe_run()
    assert status == "exit 3 False" and "absent.parquet" in err
    status, err = probe_run("--rollouts", "many")
    assert status == "exit 2 True" and "--rollouts" in err and "valid integer" in err
