"""Parquet documents: columns with units, and a JSON metadata document under the key `payloadctl`.

Shared by every Parquet format (flight, prediction and search tables); each names its schema
and version, checked on load.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from ..errors import DataError
from ..canonical import dumps_json
from .atomic import atomic_path

META_KEY = b"payloadctl"


def write_parquet(path, columns: dict[str, pa.Array], units: dict[str, str], meta: dict, schema: str, version: int) -> None:
    """Write `columns` atomically with `meta` (plus schema, version and units); same input, same bytes."""
    doc = {**meta, "schema": schema, "schema_version": version, "units": units}
    fields = [pa.field(name, arr.type, metadata={b"unit": units.get(name, "").encode()}) for name, arr in columns.items()]
    table = pa.Table.from_arrays(list(columns.values()), schema=pa.schema(fields, metadata={META_KEY: dumps_json(doc).encode()}))
    with atomic_path(path) as tmp:
        pq.write_table(table, tmp, compression="zstd", write_statistics=False)


# Arrow arrays are built from numpy buffers here, not with pa.array / to_numpy, which import pandas
# (0.3 s of every `payloadctl search` call otherwise).

_NUMERIC = {np.dtype(np.float64): pa.float64(), np.dtype(np.int64): pa.int64(), np.dtype(np.int32): pa.int32()}


def numeric_array(values) -> pa.Array:
    """A float64, int64 or int32 numpy array as an Arrow array without nulls (NaN stays a value)."""
    values = np.ascontiguousarray(values)
    if values.dtype not in _NUMERIC:
        raise TypeError(f"no Arrow column for dtype {values.dtype}")
    return pa.Array.from_buffers(_NUMERIC[values.dtype], len(values), [None, pa.py_buffer(values)])


def bool_array(values, unknown=None) -> pa.Array:
    """A boolean Arrow array; entries where `unknown` is true are null."""
    values = np.asarray(values, dtype=bool)
    valid = None if unknown is None or not np.any(unknown) else pa.py_buffer(
        np.packbits(~np.asarray(unknown, dtype=bool), bitorder="little"))
    nulls = 0 if valid is None else int(np.sum(unknown))
    return pa.Array.from_buffers(pa.bool_(), len(values), [valid, pa.py_buffer(np.packbits(values, bitorder="little"))],
                                 null_count=nulls)


def string_array(values) -> pa.Array:
    """A UTF-8 string Arrow array without nulls."""
    encoded = [str(v).encode() for v in values]
    offsets = np.zeros(len(encoded) + 1, dtype=np.int32)
    np.cumsum([len(e) for e in encoded], out=offsets[1:])
    return pa.Array.from_buffers(pa.string(), len(encoded), [None, pa.py_buffer(offsets), pa.py_buffer(b"".join(encoded))])


def float_column(table: pa.Table, name: str) -> np.ndarray:
    """Column `name` as a writable float64 array, from the Arrow buffer when it is a float64 column
    without nulls."""
    column = table.column(name).combine_chunks()
    if column.type == pa.float64() and column.null_count == 0:
        return np.frombuffer(column.buffers()[1], dtype=np.float64, count=len(column), offset=column.offset * 8).copy()
    return np.asarray(column.to_numpy(zero_copy_only=False), dtype=np.float64)


def read_parquet(path, schema: str, version: int, kind: str) -> tuple[pa.Table, dict]:
    """(table, metadata) of a payloadctl Parquet file of `schema`; DataError naming the file otherwise.

    `kind` names the format in messages ("flight table"). The metadata keeps no schema, version or units.
    """
    path = Path(path)
    if not path.is_file():
        raise DataError("file not found", str(path))
    try:
        with pq.ParquetFile(path) as handle:  # not read_table: its dataset layer imports pandas
            table = handle.read()
    except (pa.ArrowInvalid, OSError) as exc:
        raise DataError(f"not a Parquet {kind} ({str(exc).splitlines()[0]})", str(path)) from None
    raw = (table.schema.metadata or {}).get(META_KEY)
    if raw is None:
        raise DataError(f"Parquet file has no payloadctl metadata (not a {kind} written by payloadctl)", str(path))
    meta = json.loads(raw)
    if meta.get("schema") != schema:
        raise DataError(f"not a {kind} (schema {meta.get('schema')!r})", str(path))
    if meta.get("schema_version") != version:
        raise DataError(
            f"{kind} schema version {meta.get('schema_version')} is not supported (this payloadctl reads version {version})",
            str(path),
        )
    for key in ("schema", "schema_version", "units"):
        meta.pop(key, None)
    return table, meta
