"""Controller files (`controller.json`), schema `payloadctl.controller` v1 or v2 (docs/formats.md): read
and written here; the document's rules (schema, limits, seal, validation) are control.document's.

Light on purpose: json, hashlib and numpy only, so the onboard runner can load it. A file must be
byte-identical to its canonical form, so any changed byte is refused; against deliberate edits, sign
the file (`store.signing`) and load it with a trust key.
"""

from __future__ import annotations

import json
from pathlib import Path

from ..canonical import dumps_json
from ..control.document import seal, validate
from ..errors import DataError
from .atomic import write_bytes
from .signing import sign, verify


def write_controller(path, document: dict, sign_key=None) -> dict:
    """Seal (checksum) and write a controller document atomically, optionally signed.

    Parameters
    ----------
    path : str or path-like
        The JSON controller file to write.
    document : dict
        The document (from `to_controller`).
    sign_key : str or path-like, optional
        A private key file from `payloadctl keygen`.

    Returns
    -------
    dict
        The written document.
    """
    doc = seal(document)
    if sign_key is not None:
        doc = sign(doc, sign_key)
    try:
        validate(doc)  # the loader's checks: nothing written that read_controller refuses
    except DataError as exc:
        raise DataError(f"{exc.message} (not written)", str(path)) from None
    write_bytes(path, dumps_json(doc).encode())
    return doc


def read_controller(path, trust_key=None) -> dict:
    """Read and validate a controller file (format, version, checksum, shapes, finite values,
    limits, meaning).

    Parameters
    ----------
    path : str or path-like
        A controller file from export-mpc or export-shaper.
    trust_key : str or path-like, optional
        A public key file: the file must be signed by that key.

    Returns
    -------
    dict
        The document.
    """
    path = Path(path)
    try:
        raw = path.read_bytes()
    except (FileNotFoundError, IsADirectoryError):
        raise DataError("controller file not found", str(path)) from None
    try:
        doc = json.loads(raw)
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise DataError(f"not a controller file (JSON does not parse: {exc})", str(path)) from None
    except RecursionError:
        raise DataError("not a controller file (JSON nested too deeply)", str(path)) from None
    try:
        validate(doc)
        if dumps_json(doc).encode() != raw:
            raise DataError("file differs from its canonical form (edited by hand?)")
        if trust_key is not None:
            verify(doc, trust_key)
    except DataError as exc:
        raise DataError(exc.message, str(path)) from None
    return doc
