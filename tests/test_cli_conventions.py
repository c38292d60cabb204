"""Global CLI conventions: help, version, usage errors."""

from conftest import run_cli


def test_help_and_version():
    assert "Pipeline" in run_cli("--help").stdout
    assert run_cli("--version").stdout.strip().startswith("payloadctl ")


def test_unknown_command_is_a_usage_error():
    r = run_cli("no-such-command", check=2)
    assert "No such command" in r.stderr
