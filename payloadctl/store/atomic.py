"""Atomic, deterministic writes: a temporary file in the target's folder, then rename."""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import tempfile
from pathlib import Path

from ..errors import DataError, UsageError


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike):
    """Yield a temporary path beside `path`; on success rename it onto `path`, else remove it."""
    path = Path(path)
    if path.is_dir():
        raise UsageError("output path is a folder", str(path))
    folder = path.parent if str(path.parent) else Path(".")
    if not folder.is_dir():
        raise UsageError(f"output folder {folder} does not exist", str(path))
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=folder)
    os.close(fd)
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(tmp, 0o666 & ~umask)  # mkstemp makes 0600; outputs get the usual permissions
    try:
        yield Path(tmp)
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise


def write_bytes(path, payload: bytes) -> None:
    with atomic_path(path) as tmp:
        tmp.write_bytes(payload)


def dumps_json(obj) -> str:
    """Canonical JSON: sorted keys, two-space indent, no NaN, trailing newline."""
    try:
        return json.dumps(obj, sort_keys=True, indent=2, allow_nan=False) + "\n"
    except ValueError as exc:  # NaN or inf somewhere
        raise DataError(f"refusing to write non-finite numbers: {exc}") from exc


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


def read_json(path) -> dict:
    path = Path(path)
    text = read_text(path, "JSON file")
    try:
        obj = json.loads(text)
    except json.JSONDecodeError as exc:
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
