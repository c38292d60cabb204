"""White-box estimate files (JSON): schemas `payloadctl.mass-estimate` and `payloadctl.length-estimate`, v1."""

from __future__ import annotations

from ..errors import DataError
from ..canonical import is_number
from .atomic import read_json, write_json

MASS_SCHEMA = "payloadctl.mass-estimate"
LENGTH_SCHEMA = "payloadctl.length-estimate"
VERSION = 1

_REQUIRED = {
    MASS_SCHEMA: ("payload_mass_kg", "std_kg", "vehicle_mass_kg"),
    LENGTH_SCHEMA: ("cable_length_m", "effective_length_m", "damping_per_s", "method", "peaks_hz",
                    "vehicle_mass_kg", "payload_mass_kg"),
}

#: keys that must be finite numbers, with their smallest value (payload_mass_kg of a length
#: estimate and damping may be null): a mass, a length or a spread is never negative
_NUMERIC = {
    MASS_SCHEMA: {"payload_mass_kg": 0.0, "std_kg": 0.0, "vehicle_mass_kg": 0.0},
    LENGTH_SCHEMA: {"cable_length_m": 0.0, "effective_length_m": 0.0, "vehicle_mass_kg": 0.0},
}
#: keys that are either null or a number of at least this value
_OPTIONAL = {MASS_SCHEMA: {}, LENGTH_SCHEMA: {"payload_mass_kg": 0.0}}
#: keys that must be strictly above their smallest value
_STRICT = ("vehicle_mass_kg", "cable_length_m", "effective_length_m")


def _check(schema: str, doc: dict) -> None:
    """DataError unless `doc` has the schema's keys with values in range: the one check of an
    estimate document, made when it is written and when it is read."""
    missing = [k for k in _REQUIRED[schema] if k not in doc]
    if missing:
        raise DataError(f"{schema} document lacks {', '.join(missing)}")
    limits = {**_NUMERIC[schema], **{k: v for k, v in _OPTIONAL[schema].items() if doc.get(k) is not None}}
    for key, low in limits.items():
        value = doc[key]
        if not is_number(value):
            raise DataError(f"{key} must be a number, got {value!r}")
        if value < low or (key in _STRICT and value <= low):
            raise DataError(f"{key} = {value!r} is {'not positive' if key in _STRICT else 'negative'}: "
                            "no mass or length is")


def _write(path, schema: str, document: dict) -> None:
    try:
        _check(schema, document)
    except DataError as exc:
        raise DataError(f"{exc.message} (not written)", str(path)) from None
    write_json(path, {"schema": schema, "schema_version": VERSION, **document})


def _read(path, schema: str) -> dict:
    doc = read_json(path)
    if doc.get("schema") != schema:
        raise DataError(f"not a {schema} file (schema {doc.get('schema')!r})", str(path))
    if doc.get("schema_version") != VERSION:
        raise DataError(f"{schema} version {doc.get('schema_version')} is not supported (this payloadctl reads {VERSION})", str(path))
    try:
        _check(schema, doc)
    except DataError as exc:
        raise DataError(exc.message, str(path)) from None
    return doc


def write_mass_estimate(path, document: dict) -> None:
    """Write a mass estimate (schema payloadctl.mass-estimate v1) atomically as JSON.

    Parameters
    ----------
    path : str or pathlib.Path
        The file to write.
    document : dict
        The estimate (`MassReport.to_dict()` of `estimate_mass`); DataError where it lacks a required key or one is out of range.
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
        The estimate (`LengthReport.to_dict()` of `estimate_length`); DataError where it lacks a required key or one is out of range.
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
