"""Canonical JSON: the bytes every JSON artefact is written as, what a document's checksum and
signature cover, and the checks of parsed JSON values the file loaders share."""

from __future__ import annotations

import hashlib
import json
import math

from .errors import DataError


def dumps_json(obj) -> str:
    """Canonical JSON: sorted keys, two-space indent, no NaN, trailing newline."""
    try:
        return json.dumps(obj, sort_keys=True, indent=2, allow_nan=False) + "\n"
    except ValueError as exc:  # NaN or inf somewhere
        raise DataError(f"refusing to write non-finite numbers: {exc}") from exc


def content(document: dict) -> bytes:
    """The canonical JSON of `document` without its `checksum` and `signature`: what the
    checksum and the signature cover."""
    return dumps_json({k: v for k, v in document.items() if k not in ("checksum", "signature")}).encode()


def checksum(document: dict) -> str:
    """sha256 (hex) of the document's `content`."""
    return hashlib.sha256(content(document)).hexdigest()


def is_count(value) -> bool:
    """Whether a parsed JSON value is an integer (JSON true and false are not, though Python's
    bool is an int)."""
    return isinstance(value, int) and not isinstance(value, bool)


def is_number(value) -> bool:
    """Whether a parsed JSON value is a finite number (not a bool)."""
    return isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)
