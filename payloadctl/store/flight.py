"""Flight tables on disk: Parquet with the table metadata as JSON under the key `payloadctl`."""

from __future__ import annotations

import numpy as np

from ..errors import DataError
from ..table import DERIVED_UNITS, SCHEMA, SCHEMA_VERSION, UNITS, Flight, check_uniform
from .atomic import sha256_file
from .parquet import float_column, numeric_array, read_parquet, write_parquet


def write_flight(path, flight: Flight) -> None:
    """Write `flight` atomically; the same table gives the same bytes."""
    names = flight.names
    if "time" not in names:
        raise DataError("flight table has no time column", str(path))
    columns = {name: numeric_array(flight.column(name, "write")) for name in names}
    meta = {k: v for k, v in flight.meta.items() if k not in ("path", "sha256")}
    write_parquet(path, columns, {c: UNITS.get(c, DERIVED_UNITS.get(c, "")) for c in names}, meta, SCHEMA, SCHEMA_VERSION)


def read_flight(path) -> Flight:
    """Read and validate a flight table."""
    table, meta = read_parquet(path, SCHEMA, SCHEMA_VERSION, "flight table")
    data = {name: float_column(table, name) for name in table.column_names}
    if "time" not in data:
        raise DataError("flight table has no time column", str(path))
    try:
        check_uniform(data["time"], float(meta["ts"]))
    except DataError as exc:
        raise DataError(exc.message, str(path)) from None
    meta["path"] = str(path)
    meta["sha256"] = sha256_file(path)
    return Flight(data, meta)
