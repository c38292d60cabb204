"""Parquet documents: columns with units, and a JSON metadata document under the key `payloadctl`.

Shared by every Parquet format (flight, prediction and search tables); each names its schema
and version, checked on load.
"""

from __future__ import annotations

import json
from pathlib import Path

import pyarrow as pa
import pyarrow.parquet as pq

from ..errors import DataError
from .atomic import atomic_path, dumps_json

META_KEY = b"payloadctl"


def write_parquet(path, columns: dict[str, pa.Array], units: dict[str, str], meta: dict, schema: str, version: int) -> None:
    """Write `columns` atomically with `meta` (plus schema, version and units); same input, same bytes."""
    doc = {**meta, "schema": schema, "schema_version": version, "units": units}
    fields = [pa.field(name, arr.type, metadata={b"unit": units.get(name, "").encode()}) for name, arr in columns.items()]
    table = pa.Table.from_arrays(list(columns.values()), schema=pa.schema(fields, metadata={META_KEY: dumps_json(doc).encode()}))
    with atomic_path(path) as tmp:
        pq.write_table(table, tmp, compression="zstd", write_statistics=False)


def read_parquet(path, schema: str, version: int, kind: str) -> tuple[pa.Table, dict]:
    """(table, metadata) of a payloadctl Parquet file of `schema`; DataError naming the file otherwise.

    `kind` names the format in messages ("flight table"). The metadata keeps no schema, version or units.
    """
    path = Path(path)
    if not path.is_file():
        raise DataError("file not found", str(path))
    try:
        table = pq.read_table(path)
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
