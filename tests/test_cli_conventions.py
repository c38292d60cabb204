"""Global CLI conventions: help, version, usage errors."""

from conftest import run_cli


def test_help_and_version():
    assert "Pipeline" in run_cli("--help").stdout
    assert run_cli("--version").stdout.strip().startswith("payloadctl ")


def test_each_command_is_dispatched_to_the_module_that_registers_it():
    """main() imports only the running command's module (payloadctl.cli.COMMANDS): the table must
    name every command, each where it is defined."""
    import payloadctl.cli as cli
    from payloadctl.cli.app import app

    cli._register([])  # no command: every module
    defined = {info.name: info.callback.__module__.rsplit(".", 1)[1] for info in app.registered_commands}
    assert defined == cli.COMMANDS


def test_unknown_command_is_a_usage_error():
    r = run_cli("no-such-command", check=2)
    assert "No such command" in r.stderr
