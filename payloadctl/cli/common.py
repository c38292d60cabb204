"""Shared pieces of the CLI: consoles, option declarations, summary output."""

from __future__ import annotations

import json
import os
import re
from pathlib import Path

import typer
from rich.console import Console
from rich.markup import escape
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TaskProgressColumn, TextColumn, TimeElapsedColumn, TimeRemainingColumn

err_console = Console(stderr=True, soft_wrap=True)

#: the vehicle profile a command reads when given none: the Honeybee's (examples/honeybee.toml)
DEFAULT_PROFILE = Path(__file__).resolve().parents[2] / "examples" / "honeybee.toml"
JSON_OPTION = typer.Option(False, "--json", help="Print a machine-readable JSON summary on stdout (and nothing else there).")


#: the attribute of a typer Option/Argument declaring how its command uses the path: ("input",
#: None, False, False) or ("output", also, folder, parquet), set by `reads` and `writes`
PATH_ROLE = "payloadctl_path_role"



#: the largest delay count q (and so rank) that fit-* and search take [samples]
MOST_DELAYS = 500

def reads(parameter):
    """Declare a command's typer Option or Argument (a path, or a list of paths) as an input:
    checked with the command's other paths before it runs (`check_declared_paths`)."""
    setattr(parameter, PATH_ROLE, ("input", None, False, False))
    return parameter


def writes(parameter, folder: bool = False, also=None, parquet: bool = False):
    """Declare a command's typer Option or Argument as an output (a folder with `folder`):
    refused before the command runs when it names one of the command's inputs or another output
    (`check_declared_paths`). `also`: path -> {description: path} of the files written beside it
    (a key pair's .pub, a .tlog's sidecar); `parquet`: a Parquet table, named .parquet."""
    setattr(parameter, PATH_ROLE, ("output", also, folder, parquet))
    return parameter


def output_option(help_text: str, required: bool = True, also=None, parquet: bool = False):
    return writes(typer.Option(... if required else None, "-o", "--output", help=help_text, dir_okay=False, writable=True),
                  also=also, parquet=parquet)


def path_parameters(callback) -> dict:
    """{parameter name: (option name, role tuple or None)} of every parameter of a command whose
    type is a path or a list of paths (role None: declared neither by `reads` nor by `writes`)."""
    import inspect
    import typing

    hints = typing.get_type_hints(callback)
    out = {}
    for name, parameter in inspect.signature(callback).parameters.items():
        kind = hints.get(name)
        if Path not in (kind, *typing.get_args(kind)) and not any(Path in typing.get_args(a) for a in typing.get_args(kind)):
            continue
        declared = getattr(parameter.default, "param_decls", None)
        option = declared[0] if declared else name.upper()
        out[name] = (option, getattr(parameter.default, PATH_ROLE, None))
    return out


def check_declared_paths(callback, values: dict) -> None:
    """`check_paths` on the paths a command declared with `reads` and `writes`, from the values
    it is called with: the one check every command's inputs and outputs go through."""
    inputs, outputs, folders, parquet = [], {}, {}, []
    for name, (option, role) in path_parameters(callback).items():
        value = values.get(name)
        if role is None or value is None:
            continue
        paths = list(value) if isinstance(value, (list, tuple)) else [value]
        kind, also, folder, is_parquet = role
        if kind == "input":
            inputs += paths
            continue
        if is_parquet:
            parquet.append(option)
        for path in paths:
            (folders if folder else outputs)[option] = path
            if also is not None:
                outputs.update(also(Path(path)))
    check_paths(inputs, outputs, folders, parquet)


_CONTROL = re.compile(r"[\x00-\x1f\x7f-\x9f]")
_CONTROL_BUT_NEWLINE = re.compile(r"[\x00-\x09\x0b-\x1f\x7f-\x9f]")


def printable(text, newlines: bool = False) -> str:
    """`text` with control characters (terminal escapes, CR, LF unless `newlines`) shown as
    Python escapes (\x1b, \r, \n), so that strings from a log cannot drive the terminal."""
    return (_CONTROL_BUT_NEWLINE if newlines else _CONTROL).sub(lambda m: repr(m.group())[1:-1], str(text))


def emit(summary: dict, as_json: bool, human: str | None = None) -> None:
    """Print `summary` as JSON on stdout, or the human text on stderr."""
    if as_json:
        typer.echo(json.dumps(summary, sort_keys=True, allow_nan=False, default=float))
    elif human:
        err_console.print(printable(human, newlines=True), highlight=False, markup=False)


def write_json_lines(path, records: list) -> None:
    """`records` one JSON object a line (keys sorted), written atomically (the in-flight event logs)."""
    from ..store.atomic import atomic_path

    with atomic_path(path) as tmp:
        tmp.write_text("".join(json.dumps(r, sort_keys=True, allow_nan=False) + "\n" for r in records))


def info(text: str, as_json: bool = False) -> None:
    """A human message on stderr (kept even with --json: stdout stays machine-readable)."""
    err_console.print(printable(text, newlines=True), highlight=False, markup=False)


def warn(text: str) -> None:
    err_console.print(f"[yellow]warning:[/yellow] {escape(printable(text))}", highlight=False)


def progress(disable: bool = False) -> Progress:
    """A rich progress bar on stderr: done/total, rate, time left."""
    return Progress(
        TextColumn("{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TaskProgressColumn(),
        TextColumn("{task.fields[rate]}"),
        TimeElapsedColumn(),
        TimeRemainingColumn(),
        console=err_console,
        disable=disable,
        transient=False,
    )


def parse_list(text: str | None) -> list[str] | None:
    """'a,b, c' -> ['a', 'b', 'c']; None stays None."""
    if text is None:
        return None
    return [t.strip() for t in text.split(",") if t.strip()]


def input_path(path: Path) -> Path:
    """Check an input file exists (DataError naming it otherwise) and is a file or folder."""
    from ..errors import DataError

    if not path.exists():
        raise DataError("file not found", str(path))
    _readable_kind(path)
    return path


def _readable_kind(path: Path) -> None:
    """Refuse (exit 2) a FIFO, device or socket as an input: reading it could block forever."""
    from .errors import UsageError

    if path.exists() and not (path.is_file() or path.is_dir()):
        raise UsageError("not a regular file (a FIFO, device or socket): refusing to read it", str(path))


def same_file(a: Path, b: Path) -> bool:
    """Whether two paths name one file: the same inode where both exist (hard and symbolic links
    included), the same resolved path otherwise."""
    try:
        return os.path.samefile(a, b)
    except OSError:
        return os.path.realpath(a) == os.path.realpath(b)


def check_paths(inputs=(), outputs: dict | None = None, folders: dict | None = None, parquet=()) -> None:
    """Before any work: refuse (UsageError, exit 2) an output that is one of the command's inputs
    or another of its outputs, a file output that is a folder or lies in a missing folder, a
    folder output that is a file or lies in a missing folder (the folder itself is created), and a
    Parquet output (the options in `parquet`) named with another extension (a .csv that would hold
    Parquet). `inputs`: paths (None skipped); `outputs`/`folders`: {option: path}."""
    from .errors import UsageError

    ins = [Path(p) for p in inputs if p is not None]
    for source in ins:
        _readable_kind(source)
    outs = [(opt, Path(p), False) for opt, p in (outputs or {}).items() if p is not None]
    outs += [(opt, Path(p), True) for opt, p in (folders or {}).items() if p is not None]
    for i, (option, path, is_folder) in enumerate(outs):
        for source in ins:
            if same_file(path, source):
                raise UsageError(f"{option} names an input of this command ({source}): refusing to overwrite it", str(path))
        for other_option, other, _ in outs[:i]:
            if same_file(path, other):
                raise UsageError(f"{option} and {other_option} name the same file", str(path))
        if is_folder:
            if path.exists() and not path.is_dir():
                raise UsageError(f"{option} names a file, not a folder", str(path))
            if not path.exists() and not Path(os.path.realpath(path)).parent.is_dir():
                raise UsageError(f"{option}: parent folder {path.parent} does not exist", str(path))
            continue
        if path.is_dir():
            raise UsageError(f"{option} names a folder", str(path))
        target = Path(os.path.realpath(path))
        if not target.parent.is_dir():
            where = (f"{path.parent}" if not path.is_symlink() else
                     f"{target.parent} (of the symlink's target {os.readlink(path)})")
            raise UsageError(f"{option}: output folder {where} does not exist", str(path))
    for option in parquet:
        path = (outputs or {}).get(option)
        if path is not None and Path(path).suffix.lower() != ".parquet":
            raise UsageError(f"{option} writes a Parquet table: name it with the .parquet extension "
                             f"(not {Path(path).suffix or 'none'})", str(path))


def positive(values: dict) -> None:
    """Refuse (exit 2) any of {option: value} that is given and not positive."""
    from .errors import UsageError

    for option, value in values.items():
        if value is not None and not value > 0:
            raise UsageError(f"{option} must be positive, got {value:g}")


START_OPTION = typer.Option(None, "--start", help="Use the table's rows from this time on [s, the table's clock: the autopilot's, as ingest --start].")
END_OPTION = typer.Option(None, "--end", help="Use the table's rows up to this time [s, the table's clock] (included).")


def read_table(path: Path, start: float | None = None, end: float | None = None):
    """The flight table at `path` (checked and validated), cut to --start/--end (Flight.cut: the
    cut recorded in its history); errors name the file and the options."""
    from ..errors import DataError
    from ..store.flight import read_flight

    flight = read_flight(input_path(path))
    if start is not None and end is not None and end <= start:
        from .errors import UsageError

        raise UsageError(f"--end ({end:g} s) must be after --start ({start:g} s)")
    try:
        return flight.cut(start, end)
    except DataError as exc:
        raise DataError(f"{exc.message} (change --start/--end)", str(path)) from None
