"""Flight tables on disk: Parquet with the table metadata as JSON under the key `payloadctl`."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq

from ..errors import DataError
from ..table import SCHEMA, SCHEMA_VERSION, UNITS, Flight, check_uniform
from .atomic import atomic_path, dumps_json, sha256_file

META_KEY = b"payloadctl"


def write_flight(path, flight: Flight) -> None:
    """Write `flight` atomically; the same table gives the same bytes."""
    data = flight.data
    if "time" not in data.columns:
        raise DataError("flight table has no time column", str(path))
    arrays, fields = [], []
    for name in data.columns:
        col = np.ascontiguousarray(data[name].to_numpy(dtype=np.float64))
        arrays.append(pa.array(col, type=pa.float64()))
        fields.append(pa.field(name, pa.float64(), metadata={b"unit": UNITS.get(name, "").encode()}))
    meta = {k: v for k, v in flight.meta.items() if k not in ("path", "sha256")}
    meta["schema"] = SCHEMA
    meta["schema_version"] = SCHEMA_VERSION
    meta["units"] = {c: UNITS.get(c, "") for c in data.columns}
    schema = pa.schema(fields, metadata={META_KEY: dumps_json(meta).encode()})
    table = pa.Table.from_arrays(arrays, schema=schema)
    with atomic_path(path) as tmp:
        pq.write_table(table, tmp, compression="zstd", write_statistics=False)


def read_flight(path) -> Flight:
    """Read and validate a flight table."""
    path = Path(path)
    if not path.is_file():
        raise DataError("file not found", str(path))
    try:
        table = pq.read_table(path)
    except (pa.ArrowInvalid, OSError) as exc:
        raise DataError(f"not a Parquet flight table ({str(exc).splitlines()[0]})", str(path)) from None
    raw = (table.schema.metadata or {}).get(META_KEY)
    if raw is None:
        raise DataError("Parquet file has no payloadctl metadata (not written by payloadctl ingest?)", str(path))
    meta = json.loads(raw)
    if meta.get("schema") != SCHEMA:
        raise DataError(f"not a flight table (schema {meta.get('schema')!r})", str(path))
    if meta.get("schema_version") != SCHEMA_VERSION:
        raise DataError(
            f"flight table schema version {meta.get('schema_version')} is not supported "
            f"(this payloadctl reads version {SCHEMA_VERSION})",
            str(path),
        )
    data = pd.DataFrame({name: table.column(name).to_numpy() for name in table.column_names})
    if "time" not in data.columns:
        raise DataError("flight table has no time column", str(path))
    try:
        check_uniform(data["time"].to_numpy(), float(meta["ts"]))
    except DataError as exc:
        raise DataError(exc.message, str(path)) from None
    meta.pop("units", None)
    meta.pop("schema", None)
    meta.pop("schema_version", None)
    meta["path"] = str(path)
    meta["sha256"] = sha256_file(path)
    return Flight(data, meta)
