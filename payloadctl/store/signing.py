"""Ed25519 signatures of controller files (docs/formats.md, "Signature and trust").

`payloadctl keygen` makes a key pair: the private key (PKCS#8 PEM, mode 0600) stays with whoever
exports controllers; the public key (`.pub`, SubjectPublicKeyInfo PEM) goes onto the vehicle.
`sign` adds a `signature` block over the file's canonical content (`content`: every key but
`checksum` and `signature`, which the checksum covers too); the private key never enters the file. `verify` checks it
against a trusted public key. The `cryptography` package is imported only here, on use, so the
onboard runner needs it only when it is given a trust key.
"""

from __future__ import annotations

import base64
import hashlib
from pathlib import Path

from ..errors import DataError, SettingError
from ..canonical import content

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


#: the largest key file read [bytes] (an Ed25519 PEM key is about 120)
KEY_FILE_MAX_BYTES = 64 * 1024


def read_key_file(path, private: bool) -> bytes:
    """The bytes of a key file, refused (SettingError naming it) unless it is a regular file of at
    most KEY_FILE_MAX_BYTES (a FIFO or device is never read, so never hangs) with permissions as
    ssh requires: a private key owned by the user and neither group- nor world-accessible (mode
    0600 or 0400); a public key owned by the user or root and neither group- nor world-writable,
    in a folder likewise (a sticky /tmp too: anyone may create names there). Every command's
    keys are read here."""
    import os
    import stat

    path = Path(path)
    kind = "private key" if private else "public key"
    try:
        fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK | getattr(os, "O_NOCTTY", 0))
    except (FileNotFoundError, IsADirectoryError, NotADirectoryError):
        raise SettingError(f"{kind} file not found", str(path)) from None
    try:
        st = os.fstat(fd)
        if not stat.S_ISREG(st.st_mode):
            raise SettingError(f"{kind} is not a regular file (a FIFO, device or socket): refusing to read it", str(path))
        if st.st_size > KEY_FILE_MAX_BYTES:
            raise SettingError(f"{kind} file is {st.st_size} bytes, more than a key's {KEY_FILE_MAX_BYTES}", str(path))
        mode, me = stat.S_IMODE(st.st_mode), os.getuid()
        if private:
            if st.st_uid != me:
                raise SettingError(f"private key is owned by uid {st.st_uid}, not by you (uid {me})", str(path))
            if mode & 0o077:
                raise SettingError(f"private key is accessible by others (mode {mode:04o}); "
                                   f"chmod 600 {path}", str(path))
        else:
            folder = path.resolve().parent
            fs = folder.stat()
            for what, where, s in (("public key", path, st), ("the public key's folder", folder, fs)):
                if s.st_uid not in (me, 0):
                    raise SettingError(f"{what} {where} is owned by uid {s.st_uid}, not by you or root", str(path))
                if stat.S_IMODE(s.st_mode) & 0o022:
                    raise SettingError(f"{what} {where} is writable by others (mode {stat.S_IMODE(s.st_mode):04o}): "
                                       "anyone could replace the trusted key", str(path))
        with os.fdopen(fd, "rb", closefd=False) as fh:
            return fh.read(KEY_FILE_MAX_BYTES + 1)
    finally:
        os.close(fd)


def _read(path, private: bool):
    serialization, ed25519, _ = _crypto()
    path = Path(path)
    kind = "private key" if private else "public key"
    data = read_key_file(path, private)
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
    key = _read(private_key_path, private=True)
    value = key.sign(content(document))
    return {**document, "signature": {"algorithm": ALGORITHM, "key_id": key_id(key.public_key()),
                                      "value": base64.b64encode(value).decode()}}


def verify(document: dict, public_key_path) -> None:
    """Raise DataError unless `document` carries a valid signature by the key in `public_key_path`."""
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
