"""Flight-log readers (ingest) and writers (simulator).

`read_log(path, profile, ...) -> Flight` turns any supported log into the canonical flight
table; `inspect_log(path, profile)` describes what a log holds.
"""

from .reader import inspect_log, read_log

__all__ = ["read_log", "inspect_log"]
