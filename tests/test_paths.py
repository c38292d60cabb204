"""Issue 25 High 2: every command's inputs and outputs are declared once (common.reads /
common.writes on its typer parameters) and checked by one mechanism before it runs; these tests
enumerate every command, so a new one cannot miss it."""

from __future__ import annotations

import os
import typing

import pytest

from payloadctl.cli import register_all
from payloadctl.cli.app import app
from payloadctl.cli.common import check_declared_paths, path_parameters
from payloadctl.cli.errors import UsageError

register_all()
COMMANDS = {command.name: command.callback for command in app.registered_commands}


def test_every_command_declares_every_path_and_is_checked():
    """Each parameter typed as a path (or a list of them) is declared an input or an output, and
    each command runs behind the wrapper that checks them (cli._checked)."""
    assert len(COMMANDS) >= 14
    for name, callback in COMMANDS.items():
        assert getattr(callback, "checked", False), f"{name} is not wrapped by cli._checked"
        for parameter, (option, role) in path_parameters(callback.__wrapped__).items():
            assert role is not None, f"{name} {option}: declare it with common.reads or common.writes"


def _calls(callback):
    """(inputs, outputs) of a command: {parameter: is a list} and [parameter], and its defaults."""
    hints = typing.get_type_hints(callback)
    inputs, outputs = {}, []
    for parameter, (_, role) in path_parameters(callback).items():
        if role[0] == "input":
            inputs[parameter] = typing.get_origin(hints[parameter]) is list
        else:
            outputs.append(parameter)
    return inputs, outputs


CASES = [(name, kind) for name in COMMANDS for kind in ("same path", "symlink", "hard link")]


@pytest.mark.parametrize("name, kind", CASES)
def test_every_output_naming_an_input_or_another_output_is_refused(tmp_path, name, kind):
    """For every command, every (input, output) and (output, output) pair given one file (or a
    symbolic or hard link to it) is refused, naming the option."""
    callback = COMMANDS[name].__wrapped__
    inputs, outputs = _calls(callback)
    target = tmp_path / "file"
    target.write_bytes(b"x")
    alias = {"same path": target, "symlink": tmp_path / "sym", "hard link": tmp_path / "hard"}[kind]
    if kind == "symlink":
        os.symlink(target, alias)
    elif kind == "hard link":
        os.link(target, alias)
    pairs = [(i, o) for i in inputs for o in outputs] + [(a, b) for k, a in enumerate(outputs) for b in outputs[k + 1:]]
    if name != "run-controller":  # the one command that writes no file
        assert outputs, f"{name} declares no output"
    for first, second in pairs:
        values = {first: [target] if inputs.get(first) else target, second: alias}
        with pytest.raises(UsageError, match="refusing to overwrite|name the same file|names a file"):
            check_declared_paths(callback, values)
    # and distinct files pass the check
    for output in outputs:
        check_declared_paths(callback, {**{i: [target] if lst else target for i, lst in inputs.items()},
                                        output: tmp_path / "new.parquet"})


def test_derived_outputs_are_checked_too(tmp_path):
    """keygen's .pub and a .tlog's truth sidecar, written beside the declared output."""
    (tmp_path / "k.pub").write_text("x")
    with pytest.raises(UsageError, match="the public key"):
        check_declared_paths(COMMANDS["keygen"].__wrapped__, {"output": tmp_path / "k.pub"})
    with pytest.raises(UsageError, match="the truth sidecar names an input"):
        check_declared_paths(COMMANDS["simulate"].__wrapped__, {"output": tmp_path / "f.tlog",
                                                                "controller_file": tmp_path / "f.tlog.truth.json"})
