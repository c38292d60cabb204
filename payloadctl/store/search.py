"""Search result tables: Parquet, schema `payloadctl.search` v2 (docs/formats.md, "Search table")."""

from __future__ import annotations

import numpy as np
import pyarrow as pa

from ..errors import DataError
from .parquet import bool_array, numeric_array, read_parquet, string_array, write_parquet

SCHEMA = "payloadctl.search"
SCHEMA_VERSION = 2

#: fixed leading columns and their Arrow types; nmae_<output> columns follow, then the tail
HEAD = (("flight", pa.string()), ("method", pa.string()), ("delays", pa.int64()), ("rank", pa.int64()),
        ("train_samples", pa.int64()), ("train_seconds", pa.float64()))
TAIL = (("nmae_mean", pa.float64()), ("nmae_spread", pa.float64()), ("validation_nmae", pa.float64()),
        ("validation_spread", pa.float64()), ("model_dimension", pa.int64()), ("stable", pa.bool_()),
        ("max_eigenvalue_magnitude", pa.float64()))


def search_meta(result, selection: dict) -> dict:
    """The table metadata: the grid and protocol, the flights, clipping notes, the selections."""
    spec = result.spec
    return {
        "method": spec.method,
        "grid": {"delays": [int(q) for q in spec.delays], "rank_min": spec.ranks.low,
                 "rank_max": "q" if spec.ranks.high is None else spec.ranks.high,
                 "train_seconds_requested": [float(t) for t in spec.train_seconds],
                 "train_samples": [int(n) for n in result.lengths]},
        "scoring": {"protocol": spec.protocol, "test_seconds": spec.test_seconds, "rollouts": spec.rollouts,
                    "horizon_seconds": spec.horizon_seconds, "outputs": list(spec.outputs),
                    "inputs": list(spec.inputs), "stabilise": spec.stabilise, "output_scaling": spec.scaling,
                    "select_on": spec.select_on, "folds": spec.folds, "validation_seconds": spec.validation_seconds,
                    "validation_rollouts": spec.validation_rollouts},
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
            arrays.append(string_array(values))
        elif name == "stable":
            arrays.append(bool_array(values, unknown))
        else:
            arrays.append(numeric_array(np.asarray(values, dtype=np.float64 if typ == pa.float64() else np.int64)))
    meta = search_meta(result, selection)
    meta["sources"] = sources
    write_parquet(path, dict(zip((n for n, _ in fields), arrays)), {}, meta, SCHEMA, SCHEMA_VERSION)


def read_search(path):
    """Read and validate a search table.

    Parameters
    ----------
    path : str or path-like
        A search table from `payloadctl search`.

    Returns
    -------
    tuple of (pandas.DataFrame, dict)
        The rows (as `Search.to_pandas`) and the metadata (grid, scoring, selection).
    """
    table, meta = read_parquet(path, SCHEMA, SCHEMA_VERSION, "search table")
    expected = [n for n, _ in HEAD] + [f"nmae_{o}" for o in meta["scoring"]["outputs"]] + [n for n, _ in TAIL]
    if table.column_names != expected:
        raise DataError(f"search table columns {table.column_names} differ from {expected}", str(path))
    return table.to_pandas(), meta
