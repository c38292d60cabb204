"""White-box estimate files (JSON): schemas `payloadctl.mass-estimate` and `payloadctl.length-estimate`, v1."""

from __future__ import annotations

import math

from ..errors import DataError
from .atomic import read_json, write_json

MASS_SCHEMA = "payloadctl.mass-estimate"
LENGTH_SCHEMA = "payloadctl.length-estimate"
VERSION = 1

_REQUIRED = {
    MASS_SCHEMA: ("payload_mass_kg", "std_kg", "vehicle_mass_kg"),
    LENGTH_SCHEMA: ("cable_length_m", "effective_length_m", "damping_per_s", "method", "peaks_hz",
                    "vehicle_mass_kg", "payload_mass_kg"),
}

#: keys that must be finite numbers (payload_mass_kg of a length estimate and damping may be null)
_NUMERIC = {
    MASS_SCHEMA: ("payload_mass_kg", "std_kg", "vehicle_mass_kg"),
    LENGTH_SCHEMA: ("cable_length_m", "effective_length_m", "vehicle_mass_kg"),
}


def _write(path, schema: str, document: dict) -> None:
    missing = [k for k in _REQUIRED[schema] if k not in document]
    if missing:
        raise ValueError(f"{schema} document lacks {', '.join(missing)}")
    write_json(path, {"schema": schema, "schema_version": VERSION, **document})


def _read(path, schema: str) -> dict:
    doc = read_json(path)
    if doc.get("schema") != schema:
        raise DataError(f"not a {schema} file (schema {doc.get('schema')!r})", str(path))
    if doc.get("schema_version") != VERSION:
        raise DataError(f"{schema} version {doc.get('schema_version')} is not supported (this payloadctl reads {VERSION})", str(path))
    missing = [k for k in _REQUIRED[schema] if k not in doc]
    if missing:
        raise DataError(f"{schema} file lacks {', '.join(missing)}", str(path))
    for key in _NUMERIC[schema]:
        value = doc[key]
        if isinstance(value, bool) or not (isinstance(value, (int, float)) and math.isfinite(value)):
            raise DataError(f"{key} must be a number, got {value!r}", str(path))
    return doc


def write_mass_estimate(path, document: dict) -> None:
    """Write a mass estimate (schema payloadctl.mass-estimate v1) atomically as JSON.

    Parameters
    ----------
    path : str or pathlib.Path
        The file to write.
    document : dict
        The estimate (`MassReport.to_dict()` of `estimate_mass`); ValueError where it lacks a required key.
    """
    _write(path, MASS_SCHEMA, document)


def read_mass_estimate(path) -> dict:
    """Read and validate a mass estimate file (DataError naming the file where it is not one).

    Parameters
    ----------
    path : str or pathlib.Path
        The `estimate-mass -o` file (.json).

    Returns
    -------
    dict
        The document: payload_mass_kg, std_kg, vehicle_mass_kg [kg] and how they were found.
    """
    return _read(path, MASS_SCHEMA)


def write_length_estimate(path, document: dict) -> None:
    """Write a length estimate (schema payloadctl.length-estimate v1) atomically as JSON.

    Parameters
    ----------
    path : str or pathlib.Path
        The file to write.
    document : dict
        The estimate (`LengthReport.to_dict()` of `estimate_length`); ValueError where it lacks a required key.
    """
    _write(path, LENGTH_SCHEMA, document)


def read_length_estimate(path) -> dict:
    """Read and validate a length estimate file (DataError naming the file where it is not one).

    Parameters
    ----------
    path : str or pathlib.Path
        The `estimate-length -o` file (.json).

    Returns
    -------
    dict
        The document: cable_length_m, effective_length_m [m], damping_per_s, method, peaks_hz, ...
    """
    return _read(path, LENGTH_SCHEMA)
