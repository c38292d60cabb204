"""Ed25519 signatures of controller files (docs/formats.md, "Signature and trust").

`payloadctl keygen` makes a key pair: the private key (PKCS#8 PEM, mode 0600) stays with whoever
exports controllers; the public key (`.pub`, SubjectPublicKeyInfo PEM) goes onto the vehicle.
`sign` adds a `signature` block over the file's canonical content (`controller.content`: every
key but `checksum` and `signature`); the private key never enters the file. `verify` checks it
against a trusted public key. The `cryptography` package is imported only here, on use, so the
onboard runner needs it only when it is given a trust key.
"""

from __future__ import annotations

import base64
import hashlib
from pathlib import Path

from ..errors import DataError, SettingError

ALGORITHM = "ed25519"


def _crypto():
    try:
        from cryptography.exceptions import InvalidSignature
        from cryptography.hazmat.primitives import serialization
        from cryptography.hazmat.primitives.asymmetric import ed25519
    except ImportError:  # pragma: no cover - depends on the install
        raise DataError("signing and verifying controller files needs the cryptography package "
                        "(pip install cryptography)") from None
    return serialization, ed25519, InvalidSignature


def _raw_public(public_key) -> bytes:
    serialization, _, _ = _crypto()
    return public_key.public_bytes(serialization.Encoding.Raw, serialization.PublicFormat.Raw)


def key_id(public_key) -> str:
    """A short fingerprint of a public key: the first 16 hex digits of the sha256 of its 32 bytes."""
    return hashlib.sha256(_raw_public(public_key)).hexdigest()[:16]


def generate() -> tuple[bytes, bytes, str]:
    """A new key pair: (private key PEM, public key PEM, key id)."""
    serialization, ed25519, _ = _crypto()
    private = ed25519.Ed25519PrivateKey.generate()
    private_pem = private.private_bytes(serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8,
                                        serialization.NoEncryption())
    public_pem = private.public_key().public_bytes(serialization.Encoding.PEM,
                                                   serialization.PublicFormat.SubjectPublicKeyInfo)
    return private_pem, public_pem, key_id(private.public_key())


def _read(path, private: bool):
    serialization, ed25519, _ = _crypto()
    path = Path(path)
    kind = "private key" if private else "public key"
    try:
        data = path.read_bytes()
    except (FileNotFoundError, IsADirectoryError):
        raise SettingError(f"{kind} file not found", str(path)) from None
    try:
        key = (serialization.load_pem_private_key(data, password=None) if private
               else serialization.load_pem_public_key(data))
    except (ValueError, TypeError) as exc:
        hint = " (give the .key file from payloadctl keygen)" if private else " (give the .pub file from payloadctl keygen)"
        raise SettingError(f"not an unencrypted PEM {kind}: {str(exc).splitlines()[0]}{hint}", str(path)) from None
    wanted = ed25519.Ed25519PrivateKey if private else ed25519.Ed25519PublicKey
    if not isinstance(key, wanted):
        raise SettingError(f"not an Ed25519 {kind}", str(path))
    return key


def sign(document: dict, private_key_path) -> dict:
    """`document` (sealed) with a `signature` block by the private key in `private_key_path`."""
    from .controller import content

    key = _read(private_key_path, private=True)
    value = key.sign(content(document))
    return {**document, "signature": {"algorithm": ALGORITHM, "key_id": key_id(key.public_key()),
                                      "value": base64.b64encode(value).decode()}}


def verify(document: dict, public_key_path) -> None:
    """Raise DataError unless `document` carries a valid signature by the key in `public_key_path`."""
    from .controller import content

    _, _, InvalidSignature = _crypto()
    key = _read(public_key_path, private=False)
    block = document.get("signature")
    if block is None:
        raise DataError(f"controller file is unsigned; refusing it under the trust key {public_key_path}")
    if not isinstance(block, dict) or block.get("algorithm") != ALGORITHM or not isinstance(block.get("value"), str):
        raise DataError("controller signature block is malformed (expected ed25519)")
    if block.get("key_id") != key_id(key):
        raise DataError(f"controller file is signed by key {block.get('key_id')!r}, not by the trusted key "
                        f"{key_id(key)} ({public_key_path})")
    try:
        key.verify(base64.b64decode(block["value"], validate=True), content(document))
    except (InvalidSignature, ValueError):
        raise DataError(f"controller signature does not verify with the trusted key {public_key_path} "
                        "(the file was changed after signing)") from None
