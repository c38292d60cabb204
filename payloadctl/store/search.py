"""Search result tables: Parquet, schema `payloadctl.search` v1 (docs/formats.md, "Search table")."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq

from ..errors import DataError
from .atomic import atomic_path, dumps_json

SCHEMA = "payloadctl.search"
SCHEMA_VERSION = 1
META_KEY = b"payloadctl"

#: fixed leading columns and their Arrow types; nmae_<output> columns follow, then the tail
HEAD = (("flight", pa.string()), ("method", pa.string()), ("delays", pa.int64()), ("rank", pa.int64()),
        ("train_samples", pa.int64()), ("train_seconds", pa.float64()))
TAIL = (("nmae_mean", pa.float64()), ("model_dimension", pa.int64()), ("stable", pa.bool_()),
        ("max_eigenvalue_magnitude", pa.float64()))


def search_meta(result, selection: dict) -> dict:
    """The table metadata: the grid and protocol, the flights, clipping notes, the selections."""
    spec = result.spec
    return {
        "schema": SCHEMA,
        "schema_version": SCHEMA_VERSION,
        "method": spec.method,
        "grid": {"delays": [int(q) for q in spec.delays], "rank_min": spec.ranks.low,
                 "rank_max": "q" if spec.ranks.high is None else spec.ranks.high,
                 "train_seconds_requested": [float(t) for t in spec.train_seconds],
                 "train_samples": [int(n) for n in result.lengths]},
        "scoring": {"protocol": spec.protocol, "test_seconds": spec.test_seconds, "rollouts": spec.rollouts,
                    "horizon_seconds": spec.horizon_seconds, "outputs": list(spec.outputs),
                    "inputs": list(spec.inputs), "stabilise": spec.stabilise, "output_scaling": spec.scaling},
        "ts": result.ts,
        "flights": result.flights,
        "windows": result.windows,
        "notes": result.notes,
        "selection": selection,
    }


def write_search(path, result, selection: dict, sources: list[dict]) -> None:
    """Write the search table atomically; the same search gives the same bytes (no timings inside)."""
    cols = result.columns
    nmae_cols = [f"nmae_{o}" for o in result.spec.outputs]
    fields = list(HEAD) + [(c, pa.float64()) for c in nmae_cols] + list(TAIL)
    unknown = np.isnan(np.asarray(cols["max_eigenvalue_magnitude"], dtype=float))  # not computed (--stability selected)
    arrays = []
    for name, typ in fields:
        values = cols[name]
        if typ == pa.string():
            arrays.append(pa.array([str(v) for v in values], type=typ))
        elif name == "stable":
            arrays.append(pa.array(np.asarray(values, dtype=bool), type=typ, mask=unknown))
        else:
            arrays.append(pa.array(np.asarray(values), type=typ))
    meta = search_meta(result, selection)
    meta["sources"] = sources
    schema = pa.schema([pa.field(n, t) for n, t in fields], metadata={META_KEY: dumps_json(meta).encode()})
    table = pa.Table.from_arrays(arrays, schema=schema)
    with atomic_path(path) as tmp:
        pq.write_table(table, tmp, compression="zstd", write_statistics=False)


def read_search(path) -> tuple[pd.DataFrame, dict]:
    """Read and validate a search table: (rows, metadata)."""
    path = Path(path)
    if not path.is_file():
        raise DataError("file not found", str(path))
    try:
        table = pq.read_table(path)
    except (pa.ArrowInvalid, OSError) as exc:
        raise DataError(f"not a Parquet search table ({str(exc).splitlines()[0]})", str(path)) from None
    raw = (table.schema.metadata or {}).get(META_KEY)
    meta = json.loads(raw) if raw else {}
    if meta.get("schema") != SCHEMA:
        raise DataError(f"not a search table (schema {meta.get('schema')!r})", str(path))
    if meta.get("schema_version") != SCHEMA_VERSION:
        raise DataError(f"search table schema version {meta.get('schema_version')} is not supported "
                        f"(this payloadctl reads version {SCHEMA_VERSION})", str(path))
    expected = [n for n, _ in HEAD] + [f"nmae_{o}" for o in meta["scoring"]["outputs"]] + [n for n, _ in TAIL]
    if table.column_names != expected:
        raise DataError(f"search table columns {table.column_names} differ from {expected}", str(path))
    return table.to_pandas(), meta
