"""Keys and what a controller file may ask of the solver (issue 25 Medium 3, 4, 7, 8): key files
read by one loader with ssh's permission rules and never blocking, shapers signed and flown
under a trust key, a solver that would print refused."""

from __future__ import annotations

import os
import time

import pytest

pytest.importorskip("cryptography")

from conftest import run_cli_here  # noqa: E402
from mpc_helpers import controller_document  # noqa: E402

from payloadctl.errors import DataError, SettingError  # noqa: E402
from payloadctl.runner import Runner  # noqa: E402
from payloadctl.canonical import dumps_json  # noqa: E402
from payloadctl.store.controller import read_controller, seal, validate  # noqa: E402
from payloadctl.store.signing import sign  # noqa: E402


@pytest.fixture
def keys(tmp_path):
    folder = tmp_path / "keys"
    folder.mkdir(mode=0o700)
    run_cli_here("keygen", "-o", folder / "v.key")
    return folder


@pytest.fixture
def controller(tmp_path):
    path = tmp_path / "c.json"
    path.write_text(dumps_json(controller_document()[0]))
    return path


@pytest.mark.parametrize("mode", [0o666, 0o644, 0o640])
def test_a_private_key_readable_by_others_does_not_sign(keys, controller, mode):
    doc = read_controller(controller)
    assert sign(doc, keys / "v.key")["signature"]["key_id"]  # mode 0600: signs
    os.chmod(keys / "v.key", mode)
    with pytest.raises(SettingError, match=f"private key is accessible by others \\(mode {mode:04o}\\); chmod 600"):
        sign(doc, keys / "v.key")


@pytest.mark.skipif(os.getuid() != 0, reason="changing a file's owner needs root")
def test_keys_owned_by_another_user_are_refused(keys, controller):
    doc = read_controller(controller)
    signed = controller.with_name("s.json")
    signed.write_text(dumps_json(sign(doc, keys / "v.key")))
    os.chown(keys / "v.key", 1234, -1)
    with pytest.raises(SettingError, match="private key is owned by uid 1234, not by you"):
        sign(doc, keys / "v.key")
    assert Runner.load(signed, trust_key=keys / "v.pub")  # root's or one's own .pub is trusted
    os.chown(keys / "v.pub", 1234, -1)
    with pytest.raises(SettingError, match="is owned by uid 1234, not by you or root"):
        Runner.load(signed, trust_key=keys / "v.pub")


@pytest.mark.parametrize("what", ["file", "folder"])
def test_a_public_key_others_can_replace_is_not_trusted(keys, controller, what):
    signed = controller.with_name("s.json")
    signed.write_text(dumps_json(sign(read_controller(controller), keys / "v.key")))
    assert Runner.load(signed, trust_key=keys / "v.pub")
    os.chmod(keys / "v.pub" if what == "file" else keys, 0o666 if what == "file" else 0o777)
    with pytest.raises(SettingError, match="is writable by others .* anyone could replace the trusted key"):
        Runner.load(signed, trust_key=keys / "v.pub")


def test_a_fifo_or_device_as_a_key_is_refused_at_once(tmp_path, controller, keys):
    """Medium 4: --trust-key on a FIFO or /dev/zero is refused by the one key loader (library and
    every command), never read (it would block forever or fill memory)."""
    fifo = tmp_path / "k.fifo"
    os.mkfifo(fifo)
    big = tmp_path / "big.pub"
    big.write_bytes(b"x" * 100_000)
    for path, message in ((fifo, "not a regular file"), ("/dev/zero", "not a regular file"), (big, "more than a key's")):
        start = time.monotonic()
        with pytest.raises(SettingError, match=message):
            Runner.load(controller, trust_key=path)
        with pytest.raises(SettingError, match=message):
            sign(read_controller(controller), path)
        assert time.monotonic() - start < 5
    for args in (["run-controller", controller, "--trust-key", fifo, "--connect-timeout", "0.5"],
                 ["simulate", "-o", tmp_path / "s.parquet", "--controller", controller, "--trust-key", "/dev/zero"],
                 ["export-mpc", "--whitebox", "-o", tmp_path / "x.json", "--sign-key", fifo]):
        r = run_cli_here(*args, check=2)
        assert "not a regular file" in r.stderr and len(r.stderr.strip().splitlines()) == 1


def test_export_shaper_signs_and_run_controller_verifies_it(tmp_path, keys, controller):
    """Medium 7: a vehicle configured with a trust key flies a shaper signed by export-shaper
    --sign-key; an unsigned shaper is refused under that key."""
    from test_offboard import free_port

    summary = run_cli_here("export-shaper", "--from", controller, "-o", tmp_path / "signed.json", "--sign-key",
                           keys / "v.key", "--json").json()
    run_cli_here("export-shaper", "--from", controller, "-o", tmp_path / "plain.json")
    assert summary["signed_by"] and summary["signed_by"] in (tmp_path / "signed.json").read_text()
    assert Runner.load(tmp_path / "signed.json", trust_key=keys / "v.pub").setpoint == "velocity"
    with pytest.raises(DataError, match="unsigned"):
        Runner.load(tmp_path / "plain.json", trust_key=keys / "v.pub")
    r = run_cli_here("run-controller", tmp_path / "signed.json", "--trust-key", keys / "v.pub", "--connect",
                     f"udpin:127.0.0.1:{free_port()}", "--connect-timeout", "0.3", check=3)
    assert "self-tests passed" in r.stderr and "no heartbeat" in r.stderr  # loaded, verified, then no vehicle
    r = run_cli_here("run-controller", tmp_path / "plain.json", "--trust-key", keys / "v.pub", check=3)
    assert "unsigned" in r.stderr


def test_a_solver_that_prints_is_refused(controller, capfd):
    """Medium 8: solver.settings.verbose true (OSQP's banner on stdout every solve) is refused on load."""
    doc = read_controller(controller)
    loud = seal({**doc, "solver": {**doc["solver"], "settings": {**doc["solver"]["settings"], "verbose": True}}})
    with pytest.raises(DataError, match="solver setting verbose = True must be false"):
        validate(loud)
    runner = Runner(doc)
    runner.command({"vn": 0.0, "swing_n": 0.0, "vn_sp": 1.0})
    assert capfd.readouterr().out == ""
