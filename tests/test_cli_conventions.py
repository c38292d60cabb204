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

    cli.register_all()
    defined = {info.name: info.callback.__module__.rsplit(".", 1)[1] for info in app.registered_commands}
    assert defined == cli.COMMANDS


def test_the_root_help_lists_each_command_as_its_own_help_begins():
    """app.COMMAND_SUMMARIES (what --help lists, in its order, without importing the commands) names
    every command and no other, and cuts each one's help where click's listing does, for any terminal
    width (the order the modules register in depends on what a process imported first)."""
    import inspect

    from typer._click.utils import make_default_short_help

    import payloadctl.cli as cli
    from payloadctl.cli.app import COMMAND_SUMMARIES, app

    cli.register_all()
    helps = {info.name: info.help or inspect.getdoc(info.callback) for info in app.registered_commands}
    assert sorted(COMMAND_SUMMARIES) == sorted(helps) and len(helps) == len(app.registered_commands)
    for name, text in helps.items():
        first = inspect.cleandoc(text).split("\n\n")[0]
        for limit in range(20, 101):
            assert make_default_short_help(COMMAND_SUMMARIES[name], limit) == make_default_short_help(first, limit), (name, limit)


def test_unknown_command_is_a_usage_error():
    r = run_cli("no-such-command", check=2)
    assert "No such command" in r.stderr



def test_the_library_checks_choices_and_the_cli_names_its_option(tmp_path):
    """One check per choice: the library raises SettingError naming its parameter, the CLI its option (exit 2)."""
    import pytest

    import payloadctl as pc
    from conftest import EXAMPLES, FIXTURES

    flight = pc.read_flight(FIXTURES / "single-l1.0-mp0.2.parquet")
    with pytest.raises(pc.SettingError) as err:
        pc.smooth(flight, input_method="spline")
    assert err.value.setting == "input_method" and isinstance(err.value, ValueError)
    for args, message in ((["smooth", "--input-method", "spline"], "--input-method: unknown smoothing method 'spline'"),
                          (["estimate-length", "--profile", EXAMPLES / "honeybee.toml", "--method", "spline"],
                           "--method: unknown length method 'spline'")):
        r = run_cli(args[0], FIXTURES / "single-l1.0-mp0.2.parquet", *args[1:], "-o", tmp_path / "x.parquet", check=2)
        assert message in r.stderr and "Traceback" not in r.stderr
    assert not (tmp_path / "x.parquet").exists()


def test_a_parquet_output_named_csv_is_refused_before_any_work(tmp_path):
    """Issue 21: `-o x.csv` never holds Parquet: every Parquet-writing command refuses it (exit 2),
    naming the extension to use, and writes nothing."""
    from conftest import EXAMPLES, FIXTURES

    table = FIXTURES / "single-l1.0-mp0.2.parquet"
    out = tmp_path / "x.csv"
    commands = {
        "ingest": ["ingest", FIXTURES / "single-l1.0-mp0.2.ulg", "--profile", EXAMPLES / "honeybee.toml"],
        "smooth": ["smooth", table],
        "search": ["search", table, "--method", "dmdc"],
        "predict": ["predict", FIXTURES / "steps_n.csv", table],  # refused before the model is read
        "estimate-swing": ["estimate-swing", table],
    }
    for name, args in commands.items():
        r = run_cli(*args, "-o", out, check=2)
        assert "writes a Parquet table: name it with the .parquet extension (not .csv)" in r.stderr, name
        assert not out.exists()
