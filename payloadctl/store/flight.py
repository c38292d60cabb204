"""Flight tables on disk: Parquet with the table metadata as JSON under the key `payloadctl`."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pyarrow as pa

from ..errors import DataError
from ..table import SCHEMA, SCHEMA_VERSION, UNITS, Flight, check_uniform
from .atomic import sha256_file
from .parquet import read_parquet, write_parquet


def write_flight(path, flight: Flight) -> None:
    """Write `flight` atomically; the same table gives the same bytes."""
    data = flight.data
    if "time" not in data.columns:
        raise DataError("flight table has no time column", str(path))
    columns = {name: pa.array(np.ascontiguousarray(data[name].to_numpy(dtype=np.float64)), type=pa.float64())
               for name in data.columns}
    meta = {k: v for k, v in flight.meta.items() if k not in ("path", "sha256")}
    write_parquet(path, columns, {c: UNITS.get(c, "") for c in data.columns}, meta, SCHEMA, SCHEMA_VERSION)


def read_flight(path) -> Flight:
    """Read and validate a flight table."""
    table, meta = read_parquet(path, SCHEMA, SCHEMA_VERSION, "flight table")
    data = pd.DataFrame({name: table.column(name).to_numpy() for name in table.column_names})
    if "time" not in data.columns:
        raise DataError("flight table has no time column", str(path))
    try:
        check_uniform(data["time"].to_numpy(), float(meta["ts"]))
    except DataError as exc:
        raise DataError(exc.message, str(path)) from None
    meta["path"] = str(path)
    meta["sha256"] = sha256_file(path)
    return Flight(data, meta)
