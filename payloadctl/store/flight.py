"""Flight tables on disk: Parquet with the table metadata as JSON under the key `payloadctl`,
with a content checksum (columns and metadata) and a sanity check of physical ranges on load."""

from __future__ import annotations

import hashlib

import numpy as np

from ..errors import DataError
from ..table import SCHEMA, SCHEMA_VERSION, Flight, check_uniform, physical_range, unit
from ..canonical import dumps_json
from .atomic import sha256_file
from .parquet import float_column, numeric_array, read_parquet, write_parquet

def content_checksum(columns: dict[str, np.ndarray], meta: dict) -> str:
    """sha256 of every column (name, then its float64 bytes, in table order) and of the
    canonical JSON of the metadata without its checksum."""
    h = hashlib.sha256()
    for name, values in columns.items():
        h.update(name.encode() + b"\0" + np.ascontiguousarray(values, dtype="<f8").tobytes())
    h.update(dumps_json({k: v for k, v in meta.items() if k != "content_sha256"}).encode())
    return h.hexdigest()


def check_physical(data: dict[str, np.ndarray]) -> None:
    """DataError naming the first column with an infinite value or one outside its physical range
    (NaN, a missing sample, is left to the stage that reads the column)."""
    for name, values in data.items():
        kind = unit(name)
        if np.any(np.isinf(values)):
            raise DataError(f"column {name} holds infinite values")
        low, high = physical_range(name)
        finite = values[~np.isnan(values)]
        if len(finite) and (finite.min() < low or finite.max() > high):
            worst = finite.min() if finite.min() < low else finite.max()
            raise DataError(f"column {name} holds {worst:.6g} {kind}, outside the physical range "
                            f"[{low:g}, {high:g}]")


def validate_flight(data: dict[str, np.ndarray], meta: dict) -> None:
    """The checks a flight table passes when written and when loaded (DataError otherwise): a
    time column on the uniform grid of step meta["ts"], every column within its physical range."""
    if "time" not in data:
        raise DataError("flight table has no time column")
    check_uniform(data["time"], float(meta["ts"]))
    check_physical(data)


def write_flight(path, flight: Flight) -> None:
    """Write `flight` atomically, after the checks `read_flight` makes (validate_flight); the
    same table gives the same bytes.

    Parameters
    ----------
    path : str or path-like
        The Parquet file to write (schema payloadctl.flight).
    flight : Flight
        The table.
    """
    names = flight.names
    values = {name: np.asarray(flight.column(name), dtype=float) for name in names}
    meta = {k: v for k, v in flight.meta.items() if k not in ("path", "sha256", "content_sha256")}
    try:
        validate_flight(values, meta)
    except DataError as exc:  # what the next stage would refuse is never written
        raise DataError(f"{exc.message} (not written)", str(path)) from None
    meta["content_sha256"] = content_checksum(values, meta)
    columns = {name: numeric_array(v) for name, v in values.items()}
    write_parquet(path, columns, {c: unit(c) for c in names}, meta, SCHEMA, SCHEMA_VERSION)


def read_flight(path) -> Flight:
    """Read and validate a flight table: schema, content checksum, uniform time, physical ranges.

    Parameters
    ----------
    path : str or path-like
        A Parquet flight table (from ingest, smooth, estimate-swing or simulate).

    Returns
    -------
    Flight
    """
    table, meta = read_parquet(path, SCHEMA, SCHEMA_VERSION, "flight table")
    data = {name: float_column(table, name) for name in table.column_names}
    if meta.get("content_sha256") != content_checksum(data, meta):
        raise DataError("content checksum mismatch: the flight table is corrupt or was edited", str(path))
    try:
        validate_flight(data, meta)
    except DataError as exc:
        raise DataError(exc.message, str(path)) from None
    meta["path"] = str(path)
    meta["sha256"] = sha256_file(path)
    return Flight(data, meta)
