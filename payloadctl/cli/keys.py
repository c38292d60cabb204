"""`payloadctl keygen`: an Ed25519 key pair for signing controller files (docs/formats.md)."""

from __future__ import annotations

from pathlib import Path

from .errors import UsageError
from .app import app
from .common import JSON_OPTION, emit, output_option


def public_key_path(private_key: Path) -> Path:
    """The public key `keygen` writes beside a private key: the same name with the suffix .pub."""
    return private_key.with_suffix(".pub")


@app.command("keygen")
def keygen(
    output: Path = output_option("Private key file to write (PEM, mode 0600); the public key goes beside it with the suffix .pub.",
                                 also=lambda path: {"the public key": public_key_path(path)}),
    as_json: bool = JSON_OPTION,
) -> None:
    """Make an Ed25519 key pair: sign controllers with `export-mpc --sign-key KEY`, load them on the
    vehicle with `run-controller --trust-key KEY.pub`. Keep the private key off the vehicle.

    Existing key files are never replaced (remove them first)."""
    from ..store.atomic import write_bytes
    from ..store.signing import generate

    public = public_key_path(output)
    for path in (output, public):
        if path.exists() or path.is_symlink():
            raise UsageError("exists: refusing to replace a key (remove it first)", str(path))
    private_pem, public_pem, key_id = generate()
    write_bytes(output, private_pem, mode=0o600)
    write_bytes(public, public_pem, mode=0o644)
    emit({"private_key": str(output), "public_key": str(public), "key_id": key_id}, as_json,
         f"wrote {output} (private, mode 0600: keep it off the vehicle) and {public} (public, key id {key_id})")
