"""Atomic, deterministic writes: a temporary file in the target's folder, then rename."""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import shutil
import tempfile
from pathlib import Path

from ..canonical import dumps_json
from ..errors import DataError, SettingError


#: (path, backup or None) of every output renamed into place in the open transaction, if any
_journal: list[tuple[Path, Path | None]] | None = None

#: depth of nested critical sections, and the interrupt that arrived inside one
_critical = {"depth": 0, "pending": None}


def in_transaction() -> bool:
    """Whether a `transaction` is open (outputs would be rolled back by an exception now)."""
    return _journal is not None


def interrupt(exc: BaseException) -> None:
    """Raise `exc` (a signal handler's Interrupted) now, or, inside a critical section (creating a
    temporary file, a commit, a rollback), as soon as it ends: a signal can reach any thread, so
    masking it cannot keep its Python handler out of these sections; this can."""
    if _critical["depth"]:
        _critical["pending"] = exc
    else:
        raise exc


@contextlib.contextmanager
def _critical_section():
    """A critical section: an `interrupt` inside it is raised when it ends."""
    _critical["depth"] += 1
    try:
        yield
    finally:
        _critical["depth"] -= 1
        pending = _critical["pending"]
        if pending is not None and not _critical["depth"]:
            _critical["pending"] = None
            raise pending


def _remove(path: Path) -> None:
    if path.is_dir() and not path.is_symlink():
        shutil.rmtree(path, ignore_errors=True)
    else:
        with contextlib.suppress(FileNotFoundError):
            path.unlink()


@contextlib.contextmanager
def transaction():
    """Outputs written inside the block stand or fall together: on any exception (an error, an
    interrupt) every output renamed into place is removed again and what it replaced restored,
    so a failed or interrupted command leaves the files as they were. The CLI runs each command
    in one."""
    global _journal
    outer, _journal = _journal, []
    journal = _journal
    try:
        yield
    except BaseException:
        with _critical_section():
            for path, backup in reversed(journal):
                if backup is None:
                    _remove(path)
                else:
                    if path.is_dir() and not path.is_symlink():
                        _remove(path)
                    os.replace(backup, path)
        raise
    else:
        with _critical_section():
            for _, backup in journal:
                if backup is not None:
                    _remove(backup)
    finally:
        _journal = outer


def make_folder(path) -> None:
    """Create the folder `path` where missing (its parent must exist); inside a transaction, a
    folder created here is removed again, with what was written into it, when the block fails."""
    path = Path(path)
    if path.is_dir():
        return
    with _critical_section():
        path.mkdir()
        if _journal is not None:
            _journal.append((path, None))


def _temporary(path: Path, folder: bool = False) -> Path:
    """A fresh temporary file (or folder) beside `path`, named .NAME.XXXX.tmp."""
    parent = path.parent
    if folder:
        return Path(tempfile.mkdtemp(prefix=f".{path.name}.", suffix=".tmp", dir=parent))
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=parent)
    os.close(fd)
    return Path(tmp)


def commit(tmp: Path, path: Path) -> None:
    """Rename `tmp` onto `path`; inside a transaction, keep what `path` held until it ends."""
    with _critical_section():
        backup = None
        if path.is_dir() and not path.is_symlink():  # a folder cannot be renamed over: move it aside
            backup = _temporary(path, folder=True)
            os.replace(path, backup)
        elif path.exists() and _journal is not None:
            backup = _temporary(path)
            os.unlink(backup)
            try:
                os.link(path, backup)
            except OSError:  # no hard links here: copy
                shutil.copy2(path, backup)
        if _journal is not None:
            _journal.append((path, backup))
        os.replace(tmp, path)
        if _journal is None and backup is not None:
            _remove(backup)


def output_target(path) -> Path:
    """The file an output path names: through a symbolic link to its target (the link stays)."""
    path = Path(path)
    return Path(os.path.realpath(path)) if path.is_symlink() else path


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike, mode: int | None = None, folder: bool = False):
    """Yield a temporary path beside `path`; on success rename it onto `path`, else remove it.
    A symbolic link is written through (its target replaced, the link kept). `mode`: the file's
    permissions (default 0666 less the umask). With `folder`, a temporary folder replaces the
    folder `path` as a whole."""
    path = output_target(path)
    if path.is_dir() != folder and path.exists():
        raise SettingError("output path is a folder" if not folder else "output path is a file", str(path))
    parent = path.parent if str(path.parent) else Path(".")
    if not parent.is_dir():
        raise SettingError(f"output folder {parent} does not exist", str(path))
    tmp = None
    try:
        with _critical_section():  # an interrupt cannot strand the file between its creation and `tmp`
            tmp = _temporary(path, folder)
        if mode is None:
            umask = os.umask(0)
            os.umask(umask)
            mode = (0o777 if folder else 0o666) & ~umask  # mkstemp makes 0600; outputs get the usual permissions
        os.chmod(tmp, mode)
        yield tmp
        commit(tmp, path)
    except BaseException as exc:
        if tmp is not None:
            _remove(tmp)
        if isinstance(exc, OSError):  # disk full, read-only, no permission: name the output, not the temporary
            raise DataError(f"cannot write: {exc.strerror or exc}", str(path)) from None
        raise


def write_bytes(path, payload: bytes, mode: int | None = None) -> None:
    with atomic_path(path, mode) as tmp:
        tmp.write_bytes(payload)


def write_json(path, obj) -> None:
    write_bytes(path, dumps_json(obj).encode())


def read_text(path, kind: str) -> str:
    """The text of `path`; DataError naming the file if absent or not text (`kind` names the format)."""
    path = Path(path)
    try:
        return path.read_text()
    except FileNotFoundError:
        raise DataError(f"{kind} not found", str(path)) from None
    except (IsADirectoryError, UnicodeDecodeError) as exc:
        raise DataError(f"not a {kind} ({exc.__class__.__name__})", str(path)) from None


def _no_constant(name: str):
    raise ValueError(f"{name} is not a JSON number")


def read_json(path) -> dict:
    path = Path(path)
    text = read_text(path, "JSON file")
    try:
        obj = json.loads(text, parse_constant=_no_constant)
    except json.JSONDecodeError as exc:
        raise DataError(f"not valid JSON: {exc}", str(path)) from None
    except RecursionError:
        raise DataError("JSON nested too deeply to be a payloadctl document", str(path)) from None
    except ValueError as exc:  # NaN or Infinity, which JSON does not have
        raise DataError(f"not valid JSON: {exc}", str(path)) from None
    if not isinstance(obj, dict):
        raise DataError("JSON document is not an object", str(path))
    return obj


def sha256_file(path, chunk: int = 1 << 20) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        while block := fh.read(chunk):
            h.update(block)
    return h.hexdigest()
