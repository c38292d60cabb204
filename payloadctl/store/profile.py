"""Vehicle profiles on disk (TOML)."""

from __future__ import annotations

import tomllib
from pathlib import Path

import tomli_w

from ..errors import DataError
from ..profile import Profile
from .atomic import write_bytes


def read_profile(path) -> Profile:
    """Read and validate a vehicle profile (TOML, docs/formats.md).

    Parameters
    ----------
    path : str or pathlib.Path
        The profile file.

    Returns
    -------
    Profile
    """
    path = Path(path)
    try:
        doc = tomllib.loads(path.read_text())
    except FileNotFoundError:
        raise DataError("profile not found", str(path)) from None
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise DataError(f"profile does not parse: {exc}", str(path)) from None
    return Profile.from_dict(doc, str(path))


def write_profile(path, document: dict) -> None:
    """Write a profile document (e.g. `MassReport.calibrated_profile`) atomically as TOML.

    Parameters
    ----------
    path : str or pathlib.Path
        The file to write.
    document : dict
        The profile document (`Profile.document` with changes).
    """
    try:
        Profile.from_dict(document, str(path))  # the loader's checks: nothing written that read_profile refuses
    except DataError as exc:
        raise DataError(f"{exc.message} (not written)", str(path)) from None
    write_bytes(path, tomli_w.dumps(document).encode())
