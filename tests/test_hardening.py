"""Hardening (issue 15): inputs never destroyed, interrupts honest, controllers signed and
checked for meaning, nonsense refused. Each test names the numbered case it covers."""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from conftest import FIXTURES, ROOT, run_cli, run_cli_here


def start_cli(*args, cwd) -> subprocess.Popen:
    """The CLI as a terminal starts it: the signals under test at their default disposition (a test
    run under nohup or a background job inherits SIGHUP or SIGINT ignored, which the CLI rightly keeps)."""
    env = {**os.environ, "PYTHONPATH": str(ROOT), "COLUMNS": "120"}

    def default_signals():
        for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP):
            signal.signal(sig, signal.SIG_DFL)

    return subprocess.Popen([sys.executable, "-m", "payloadctl", *map(str, args)], cwd=cwd, env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, preexec_fn=default_signals)


def handlers_installed(pid: int) -> bool:
    """True once the CLI catches SIGTERM (its interrupt handlers are in place)."""
    try:
        status = Path(f"/proc/{pid}/status").read_text()
    except OSError:
        return False
    caught = int(next(line for line in status.splitlines() if line.startswith("SigCgt:")).split()[1], 16)
    return bool(caught & (1 << (signal.SIGTERM - 1)))


def wait_for(condition, timeout=30.0, step=0.005) -> bool:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if condition():
            return True
        time.sleep(step)
    return False


def _alive(pid: int) -> bool:
    """Whether process `pid` still runs (a zombie awaiting its reaper has ended)."""
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] != "Z"
    except OSError:
        return False


def children(pid: int) -> list[int]:
    out = []
    for entry in os.listdir("/proc"):
        if entry.isdigit():
            try:
                stat = Path(f"/proc/{entry}/stat").read_text()
            except OSError:
                continue
            if int(stat.rsplit(")", 1)[1].split()[1]) == pid:
                out.append(int(entry))
    return out


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM, signal.SIGHUP])
def test_2_6_an_interrupt_exits_128_plus_signal_with_one_line_and_no_output(tmp_path, sig):
    """Cases 2 and 6: Ctrl-C (and SIGTERM, SIGHUP) during simulate: exit 130 (143, 129), one line
    on stderr, no output and no temporary file. The simulator's kernels are compiled first, and
    the signal comes once the run is under way: a SIGHUP 0.3 s after the handlers were in place
    twice ended with exit 0 or 1 in full-suite runs in the background (not reproduced alone; cause
    not found, numba's kernel-cache loading suspected)."""
    warm = tmp_path / "warm"
    warm.mkdir()
    run_cli("simulate", "-o", warm / "w.parquet", "--duration", "2")
    shutil.rmtree(warm)
    proc = start_cli("simulate", "-o", "out.parquet", "--duration", "7200", cwd=tmp_path)  # minutes: cannot end first
    assert wait_for(lambda: handlers_installed(proc.pid), timeout=120)
    time.sleep(1.5)
    assert proc.poll() is None, proc.communicate()
    proc.send_signal(sig)
    out, err = proc.communicate(timeout=60)
    assert proc.returncode == 128 + sig
    assert out == "" and err.strip().splitlines() == [f"payloadctl: interrupted by {signal.Signals(sig).name} (no output written)"]
    assert os.listdir(tmp_path) == []


def test_6_sigterm_during_the_write_leaves_no_temporary_file(tmp_path):
    """Case 6: SIGTERM while the output's temporary file is being written: it is removed, no output."""
    proc = start_cli("simulate", "-o", "out.ulg", "--duration", "600", cwd=tmp_path)
    assert wait_for(lambda: any(n.endswith(".tmp") for n in os.listdir(tmp_path)) or proc.poll() is not None, step=0.001,
                    timeout=120)
    assert proc.poll() is None, "the write finished before the signal could be sent"
    proc.send_signal(signal.SIGTERM)
    out, err = proc.communicate(timeout=60)
    assert proc.returncode == 143, err
    assert os.listdir(tmp_path) == []


def test_6_sigterm_on_search_with_workers_ends_the_workers(tmp_path):
    """Case 6: SIGTERM on `search -j 2` terminates its worker processes and writes nothing."""
    proc = start_cli("search", FIXTURES / "single-l1.0-mp0.2.parquet", "-o", "s.parquet", "--method", "dmdc",
                     "-j", "2", "--test-seconds", "20", "--horizon-seconds", "5", "--train-seconds", "30",
                     "--delays", "2:200", "--select-on", "test", cwd=tmp_path)
    # resource tracker + 2 workers; deadlines generous (conditions, not sleeps): another pytest worker may load the cores
    assert wait_for(lambda: len(children(proc.pid)) >= 3 or proc.poll() is not None, timeout=120)
    kids = children(proc.pid)
    proc.send_signal(signal.SIGTERM)
    proc.communicate(timeout=120)
    assert proc.returncode == 143
    assert wait_for(lambda: not any(_alive(k) for k in kids), timeout=120)
    assert os.listdir(tmp_path) == []


@pytest.fixture(scope="module")
def work(tmp_path_factory):
    """A folder with a log, a profile, a table and a model (copies: the tests try to overwrite them)."""
    import shutil

    folder = tmp_path_factory.mktemp("inputs")
    shutil.copy(FIXTURES / "single-l1.0-mp0.2.ulg", folder / "raw.ulg")
    shutil.copy(ROOT / "examples" / "honeybee.toml", folder / "prof.toml")
    shutil.copy(FIXTURES / "single-l1.0-mp0.2.parquet", folder / "t.parquet")
    run_cli_here("fit-dmdc", "t.parquet", "-o", "m.json", "-q", "3", "-p", "4", "--test-seconds", "20", cwd=folder)
    os.symlink("raw.ulg", folder / "link.ulg")
    os.link(folder / "raw.ulg", folder / "hard.ulg")
    return folder


SAME_PATH_CASES = {
    "ingest -o log": ["ingest", "raw.ulg", "-o", "raw.ulg"],
    "ingest -o symlink to log": ["ingest", "raw.ulg", "-o", "link.ulg"],
    "ingest -o hard link to log": ["ingest", "raw.ulg", "-o", "hard.ulg"],
    "ingest -o profile": ["ingest", "raw.ulg", "--profile", "prof.toml", "-o", "prof.toml"],
    "smooth -o table": ["smooth", "t.parquet", "-o", "t.parquet"],
    "fit -o table": ["fit-dmdc", "t.parquet", "-o", "./t.parquet", "-q", "2", "-p", "2"],
    "search --model X -o X": ["search", "t.parquet", "-o", "s.parquet", "--model", "s.parquet", "--method", "dmdc"],
    "search -o table": ["search", "t.parquet", "-o", "t.parquet", "--method", "dmdc"],
    "predict -o X --plot X": ["predict", "m.json", "t.parquet", "-o", "x.parquet", "--plot", "x.parquet"],
    "predict -o model": ["predict", "m.json", "t.parquet", "-o", "m.json"],
    "export-mpc -o model": ["export-mpc", "m.json", "-o", "m.json"],
    "export-mpc --codegen model": ["export-mpc", "m.json", "-o", "c.json", "--codegen", "m.json"],
    "estimate-mass -o profile": ["estimate-mass", "t.parquet", "--profile", "prof.toml", "-o", "prof.toml"],
    "estimate-length --plot table": ["estimate-length", "t.parquet", "--profile", "prof.toml", "--plot", "t.parquet"],
    # issue 25 High 2: the commands that still overwrote an input
    "estimate-swing -o table": ["estimate-swing", "t.parquet", "-o", "t.parquet"],
    "estimate-swing --plot table": ["estimate-swing", "t.parquet", "-o", "s.parquet", "--plot", "t.parquet"],
    "estimate-swing --mass-estimate M -o M": ["estimate-swing", "t.parquet", "--mass-estimate", "m.json", "-o", "m.json"],
    "export-shaper --from C -o C": ["export-shaper", "--from", "m.json", "-o", "m.json"],
    "export-shaper --from C -o symlink to C": ["export-shaper", "--from", "raw.ulg", "-o", "link.ulg"],
    "export-shaper --from C -o hard link to C": ["export-shaper", "--from", "raw.ulg", "-o", "hard.ulg"],
    "export-mpc --swing-estimator E -o E": ["export-mpc", "m.json", "--swing-estimator", "t.parquet", "-o", "t.parquet"],
    "search --validate-on X -o X": ["search", "t.parquet", "--validate-on", "raw.ulg", "-o", "hard.ulg", "--method", "dmdc"],
}


@pytest.mark.parametrize("args", SAME_PATH_CASES.values(), ids=SAME_PATH_CASES.keys())
def test_3_an_output_naming_an_input_is_refused_before_any_work(work, args):
    """Case 3: an output that resolves to an input (or to another output) is a usage error (exit 2),
    and the input is left byte-identical."""
    before = {p.name: p.read_bytes() for p in work.iterdir() if p.is_file()}
    r = run_cli_here(*args, check=2, cwd=work)  # in this process: the refusal is the entry point's own, before any work
    assert "refusing to overwrite" in r.stderr or "name the same file" in r.stderr or "names a file" in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1
    assert {p.name: p.read_bytes() for p in work.iterdir() if p.is_file()} == before


# --- case 4: controller files checked for meaning, and signed ---------------------------------

def _controller_file(tmp_path, edit=None, name="c.json") -> Path:
    """The test cart-pendulum controller, optionally edited, with its checksum recomputed."""
    import copy

    from mpc_helpers import controller_document
    from payloadctl.canonical import dumps_json
    from payloadctl.store.controller import seal

    doc = copy.deepcopy(controller_document()[0])
    if edit is not None:
        edit(doc)
    path = tmp_path / name
    path.write_text(dumps_json(seal(doc)))
    return path


def _swap_labels(d):
    a, b = d["signals"]["outputs"]
    a["name"], b["name"] = b["name"], a["name"]


def _swap_labels_and_roles(d):
    _swap_labels(d)
    d["roles"] = {"velocity_outputs": [1], "swing_outputs": [0]}
    d["signals"]["references"][0]["output"] = "vn"


def _negate(d, key):
    d["model"][key] = (-__import__("numpy").asarray(d["model"][key])).tolist()


TAMPERING = {
    "reversed input effect": (lambda d: _negate(d, "B"), "wrong way"),
    "swapped output labels": (_swap_labels, "drives output 'swing_n' as its velocity"),
    "swapped output labels and roles": (_swap_labels_and_roles, "wrong way"),
    "velocity scale -1": (lambda d: d["signals"]["outputs"][0].update(scale=-1.0), "output scales"),
    "renamed input": (lambda d: d["signals"]["inputs"][0].update(name="accel_n"), "input names"),
    "input renamed to the other axis": (lambda d: d["signals"]["inputs"][0].update(name="ae_sp"), "it must be ve"),
    "renamed reference": (lambda d: d["signals"]["references"][0].update(name="ve_sp"), "reference 0 must be vn_sp"),
    "self-test tolerance 1e9": (lambda d: d["solver"].update(self_test_tolerance=1e9), "self-test tolerance"),
    "huge estimator gain": (lambda d: d["estimator"].update(
        gain=(1e3 * __import__("numpy").asarray(d["estimator"]["gain"])).tolist()), "estimator gain"),
    "solver max_iter 1e9": (lambda d: d["solver"]["settings"].update(max_iter=10**9), "max_iter"),
    "unknown solver setting": (lambda d: d["solver"]["settings"].update(linsys_solver="evil"), "not one the runner accepts"),
}


@pytest.mark.parametrize("edit, message", TAMPERING.values(), ids=TAMPERING.keys())
def test_4_edited_controller_with_recomputed_checksum_is_refused(tmp_path, edit, message):
    """Case 4: each edit the issue lists passes the (recomputed) checksum and is refused on meaning."""
    from payloadctl.errors import DataError
    from payloadctl.runner import Runner
    from payloadctl.store.controller import read_controller

    path = _controller_file(tmp_path, edit)
    with pytest.raises(DataError, match=message):
        read_controller(path)
    with pytest.raises(DataError, match=message):
        Runner.load(path)


def test_4_untouched_controller_still_loads(tmp_path):
    from payloadctl.runner import Runner

    assert Runner.load(_controller_file(tmp_path)).inputs == ["an_sp"]


def test_4_run_controller_refuses_an_edited_file_before_connecting(tmp_path):
    path = _controller_file(tmp_path, TAMPERING["renamed input"][0])
    r = run_cli("run-controller", path, "--connect", "udpin:127.0.0.1:9", "--connect-timeout", "0.5", check=3)
    assert "input names" in r.stderr and len(r.stderr.strip().splitlines()) == 1


@pytest.fixture(scope="module")
def keys(tmp_path_factory):
    folder = tmp_path_factory.mktemp("keys")
    run_cli("keygen", "-o", folder / "vehicle.key")
    run_cli("keygen", "-o", folder / "other.key")
    return folder


def test_4_keygen_writes_a_private_key_0600_and_the_public_key_beside_it(keys):
    assert (keys / "vehicle.key").stat().st_mode & 0o777 == 0o600
    assert b"PRIVATE KEY" in (keys / "vehicle.key").read_bytes()
    assert b"PUBLIC KEY" in (keys / "vehicle.pub").read_bytes()
    before = (keys / "vehicle.key").read_bytes()
    r = run_cli("keygen", "-o", keys / "vehicle.key", check=2)  # an existing key is never replaced
    assert "refusing to replace a key" in r.stderr and (keys / "vehicle.key").read_bytes() == before


def test_4_signed_controller_loads_under_its_trust_key_and_nothing_else_does(keys, tmp_path):
    """Signature and trust: signed by the trusted key -> loads; unsigned, signed by another key,
    or edited after signing (checksum recomputed) -> refused."""
    import json

    from payloadctl.errors import DataError
    from payloadctl.runner import Runner
    from payloadctl.canonical import dumps_json
    from payloadctl.store.controller import read_controller, seal
    from payloadctl.store.signing import sign

    unsigned = _controller_file(tmp_path)
    doc = read_controller(unsigned)
    signed, other = tmp_path / "signed.json", tmp_path / "other.json"
    signed.write_text(dumps_json(sign(doc, keys / "vehicle.key")))
    other.write_text(dumps_json(sign(doc, keys / "other.key")))
    trust = keys / "vehicle.pub"
    assert Runner.load(signed, trust_key=trust).inputs == ["an_sp"]
    assert Runner.load(unsigned).inputs == ["an_sp"]  # no trust key: checksum and meaning only
    with pytest.raises(DataError, match="unsigned"):
        Runner.load(unsigned, trust_key=trust)
    with pytest.raises(DataError, match="not by the trusted key"):
        Runner.load(other, trust_key=trust)
    edited = json.loads(signed.read_text())
    edited["bounds"]["rate_limit"] = 100.0  # a meaningful edit, checksum recomputed, signature kept
    resealed = {**seal(edited), "signature": edited["signature"]}
    (tmp_path / "edited.json").write_text(dumps_json(resealed))
    with pytest.raises(DataError, match="does not verify"):
        Runner.load(tmp_path / "edited.json", trust_key=trust)
    # the private key never enters the file
    private = (keys / "vehicle.key").read_text().split("-----")[2].strip()
    assert private not in signed.read_text() and "PRIVATE" not in signed.read_text()


def test_4_cli_signs_on_export_and_refuses_without_a_valid_signature(keys, work, tmp_path):
    """Case 4: export-mpc --sign-key signs; simulate and run-controller refuse an unsigned file or one
    signed by another key (exit 3, one line) and fly the one signed by the trusted key (in this
    process: the entry point's main, seven commands without seven interpreter starts)."""
    out = tmp_path / "c.json"
    summary = run_cli_here("export-mpc", work / "m.json", "--stabilise", "--control-model", "identified", "-o", out,
                           "--sign-key", keys / "vehicle.key", "--json").json()
    assert summary["signed_by"] and summary["signed_by"] in out.read_text()
    plain = tmp_path / "plain.json"
    run_cli_here("export-mpc", work / "m.json", "--stabilise", "--control-model", "identified", "-o", plain)
    for path, trust, message in ((plain, "vehicle.pub", "unsigned"), (out, "other.pub", "not by the trusted key")):
        r = run_cli_here("simulate", "-o", tmp_path / "s.parquet", "--duration", "5", "--controller", path,
                         "--trust-key", keys / trust, check=3)
        assert message in r.stderr and len(r.stderr.strip().splitlines()) == 1
        r = run_cli_here("run-controller", path, "--trust-key", keys / trust, "--connect", "udpin:127.0.0.1:9",
                         "--connect-timeout", "0.5", check=3)
        assert message in r.stderr
    assert not (tmp_path / "s.parquet").exists()
    run_cli_here("simulate", "-o", tmp_path / "s.parquet", "--duration", "5", "--controller", out,
                 "--trust-key", keys / "vehicle.pub")
    assert (tmp_path / "s.parquet").exists()


def test_4_runner_imports_cryptography_only_with_a_trust_key(tmp_path):
    code = ("import sys; from payloadctl.runner import Runner; Runner.load(sys.argv[1]); "
            "print('cryptography' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code, str(_controller_file(tmp_path))], capture_output=True,
                         text=True, env={**os.environ, "PYTHONPATH": str(ROOT)}, check=True).stdout
    assert out.strip() == "False"


NON_FINITE = {
    "export-mpc --stability-tolerance nan": (["export-mpc", "m.json", "-o", "c.json", "--stability-tolerance", "nan"], "--stability-tolerance"),
    "run-controller --stale-after inf": (["run-controller", "c.json", "--stale-after", "inf"], "--stale-after"),
    "run-controller --duration nan": (["run-controller", "c.json", "--duration", "nan"], "--duration"),
    "simulate --duration inf": (["simulate", "-o", "s.parquet", "--duration", "inf"], "--duration"),
    "simulate --length nan": (["simulate", "-o", "s.parquet", "--length", "nan"], "--length"),
    "ingest --ts nan": (["ingest", "raw.ulg", "-o", "f.parquet", "--ts", "nan"], "--ts"),
    "predict --start-seconds inf": (["predict", "m.json", "t.parquet", "--start-seconds", "1,inf"], "--start-seconds"),
    "search --train-seconds inf": (["search", "t.parquet", "-o", "s.parquet", "--method", "dmdc", "--train-seconds", "inf"], "--train-seconds"),
    "estimate-mass --forgetting nan": (["estimate-mass", "t.parquet", "--profile", "prof.toml", "--forgetting", "nan"], "--forgetting"),
}


@pytest.mark.parametrize("args, option", NON_FINITE.values(), ids=NON_FINITE.keys())
def test_9_nan_and_inf_options_are_refused(work, args, option):
    """Case 9: a NaN or infinite number in any option is a usage error naming the option (exit 2)."""
    r = run_cli_here(*args, check=2, cwd=work)  # in this process, as case 3
    assert option in r.stderr and "finite" in r.stderr and len(r.stderr.strip().splitlines()) == 1
    assert not (work / "c.json").exists() and not (work / "s.parquet").exists()


def test_13_a_diverging_simulation_exits_non_zero_and_writes_nothing(tmp_path):
    r = run_cli_here("simulate", "-o", "w.parquet", "--wind", "1e6", "--duration", "20", check=2, cwd=tmp_path)
    assert "diverged" in r.stderr and len(r.stderr.strip().splitlines()) == 1
    assert os.listdir(tmp_path) == []


NONSENSE = {
    "simulate --seed -1": (["simulate", "-o", "s.parquet", "--duration", "2", "--seed", "-1"], 2, "--seed"),
    "simulate --duration 1e-6": (["simulate", "-o", "s.parquet", "--duration", "1e-6"], 2, "duration"),
    "simulate --length -99": (["simulate", "-o", "s.parquet", "--duration", "2", "--length", "-99"], 2, "length"),
    "estimate-length --payload-mass -0.2": (["estimate-length", "t.parquet", "--profile", "prof.toml", "--method", "fft",
                                              "--payload-mass", "-0.2"], 2, "--payload-mass"),
    "estimate-length --true-length -99": (["estimate-length", "t.parquet", "--profile", "prof.toml", "--true-length", "-99"],
                                          2, "--true-length"),
    "estimate-length --diff-window -1": (["estimate-length", "t.parquet", "--profile", "prof.toml", "--diff-window", "-1"],
                                         2, "--diff-window"),
    "estimate-mass --true-mass -1": (["estimate-mass", "t.parquet", "--profile", "prof.toml", "--true-mass", "-1"], 2, "--true-mass"),
    "smooth --state-window 1e9": (["smooth", "t.parquet", "-o", "s.parquet", "--state-window", "1000000000"], 2, "--state-window"),
    "run-controller bad connection string": (["run-controller", "c.json", "--connect", "bogus:xx"], 2, "not a MAVLink connection string"),
    "run-controller unknown host": (["run-controller", "c.json", "--connect", "udp:999.1.1.1:1"], 2, "cannot open the MAVLink connection"),
    "run-controller missing serial device": (["run-controller", "c.json", "--connect", "/dev/nonexistent-tty"], 2, "cannot open"),
    "malformed controller JSON": (["run-controller", "bad.json"], 3, "does not parse"),
    "malformed model JSON": (["export-mpc", "bad.json", "-o", "c2.json"], 3, "not valid JSON"),
    "unwritable output folder": (["simulate", "-o", "/proc/s.parquet", "--duration", "2"], 3, "cannot write"),
}


@pytest.mark.parametrize("args, code, message", NONSENSE.values(), ids=NONSENSE.keys())
def test_14_bad_inputs_exit_2_or_3_with_one_line_not_an_internal_error(work, args, code, message):
    """Case 14: inputs that gave "internal error" (exit 1) or were accepted as nonsense."""
    (work / "bad.json").write_text("{not json")
    if not (work / "c.json").exists():
        run_cli_here("export-mpc", "m.json", "--stabilise", "--control-model", "identified", "-o", "c.json", cwd=work)
    r = run_cli_here(*args, check=code, cwd=work)  # in this process, as case 3
    assert message in r.stderr and "internal error" not in r.stderr
    assert not (work / "s.parquet").exists()


@pytest.mark.parametrize("line, message", [
    ("[rigging]\nlength_ofset_m = 0.1\n", "rigging.length_ofset_m is unknown; did you mean rigging.length_offset_m?"),
    ("[thrust]\nthr_mdl_fc = 0.3\n", "thrust.thr_mdl_fc is unknown; did you mean thrust.thr_mdl_fac?"),
    ("vehicle_mass = 1.0\n", "vehicle_mass is unknown; did you mean vehicle_mass_kg?"),
    ("[swing_sensor.about_y]\nchannel_id = 1\nscale_deg = 1.0\noffset_deg = 0.0\nofset_rad = 0.1\n",
     "swing_sensor.about_y.ofset_rad is unknown; did you mean swing_sensor.about_y.offset_rad?"),
])
def test_12_unknown_profile_keys_are_errors_with_a_suggestion(tmp_path, line, message):
    from payloadctl.errors import DataError
    from payloadctl.store.profile import read_profile

    (tmp_path / "p.toml").write_text("vehicle_mass_kg = 0.8\n" + line)
    with pytest.raises(DataError, match=message.replace(".", r"\.").replace("?", r"\?")):
        read_profile(tmp_path / "p.toml")
    assert read_profile(ROOT / "examples" / "honeybee.toml").vehicle_mass_kg > 0  # the documented profile still reads


def test_7_codegen_replaces_only_what_it_generated(tmp_path):
    """Case 7: --codegen DIR never deletes foreign content: a DIR/osqp with a file payloadctl did
    not write is refused (exit 2) and kept, with no controller file left; a second export into
    a folder of its own replaces its files and keeps the user's."""
    import shutil

    from payloadctl.runner import Runner
    from payloadctl.store import codegen

    runner = Runner.load(_controller_file(tmp_path))
    gen = tmp_path / "gen"
    (gen / "osqp").mkdir(parents=True)
    (gen / "osqp" / "mine.c").write_text("precious")
    with pytest.raises(Exception, match="did not generate"):
        codegen.emit(runner, gen)
    assert (gen / "osqp" / "mine.c").read_text() == "precious"
    shutil.rmtree(gen / "osqp")
    (gen / "notes.txt").write_text("keep me")
    codegen.emit(runner, gen)
    first = (gen / "osqp" / "payloadctl_workspace.c").read_bytes()
    codegen.emit(runner, gen)  # its own output is replaced, byte for byte (no time stamp in it)
    assert (gen / "osqp" / "payloadctl_workspace.c").read_bytes() == first
    assert b"autogenerated by OSQP" in first and not [p for p in (gen / "osqp").rglob("*.[ch]")
                                                      if codegen.OSQP_STAMP.search(p.read_bytes())]
    assert (gen / "notes.txt").read_text() == "keep me" and (gen / "build.sh").stat().st_mode & 0o111
    (gen / "osqp" / "added.c").write_text("user edit")
    with pytest.raises(Exception, match="added.c"):
        codegen.emit(runner, gen)
    assert (gen / "osqp" / "added.c").exists()


def test_5_7_failing_codegen_leaves_no_controller_file(work, tmp_path):
    """Cases 5 and 7 through the CLI: export-mpc refuses a foreign osqp/ (exit 2), writes no controller."""
    (tmp_path / "gen" / "osqp").mkdir(parents=True)
    (tmp_path / "gen" / "osqp" / "mine.c").write_text("precious")
    r = run_cli("export-mpc", work / "m.json", "--stabilise", "--control-model", "identified", "-o", tmp_path / "c.json", "--codegen", tmp_path / "gen",
                check=2)
    assert "did not generate" in r.stderr
    assert not (tmp_path / "c.json").exists() and (tmp_path / "gen" / "osqp" / "mine.c").read_text() == "precious"


def test_5_a_failing_plot_or_model_leaves_no_main_output(work, tmp_path):
    """Case 5: predict -o P --plot BAD and search -o S --model BAD write nothing (and a file -o
    would have replaced is restored)."""
    out = tmp_path / "p.parquet"
    out.write_bytes(b"old contents")
    r = run_cli_here("predict", work / "m.json", work / "t.parquet", "-o", out, "--plot", "/proc/p.png", "--rollouts", "2",
                     "--horizon-seconds", "5", check=3)
    assert "cannot write" in r.stderr and out.read_bytes() == b"old contents"
    r = run_cli_here("search", work / "t.parquet", "-o", tmp_path / "s.parquet", "--method", "dmdc", "--delays", "2:4",
                     "--rank", "2:4", "--test-seconds", "20", "--horizon-seconds", "5", "--train-seconds", "5",
                     "--select-on", "test", "--model", "/proc/m.json", check=3)
    assert "cannot write" in r.stderr and not (tmp_path / "s.parquet").exists()
    assert sorted(os.listdir(tmp_path)) == ["p.parquet"]


def test_5_search_checks_its_output_folder_before_searching(work, tmp_path):
    r = run_cli_here("search", work / "t.parquet", "-o", tmp_path / "missing" / "s.parquet", "--method", "dmdc", check=2)
    assert "does not exist" in r.stderr and "combinations" not in r.stderr and "search dmdc" not in r.stderr


def test_5_transaction_restores_replaced_files_on_any_exception(tmp_path):
    from payloadctl.errors import Interrupted
    from payloadctl.store.atomic import transaction, write_bytes

    (tmp_path / "a").write_bytes(b"A0")
    with pytest.raises(Interrupted):
        with transaction():
            write_bytes(tmp_path / "a", b"A1")
            write_bytes(tmp_path / "b", b"B1")
            assert (tmp_path / "a").read_bytes() == b"A1"
            raise Interrupted(signal.SIGTERM)
    assert sorted(os.listdir(tmp_path)) == ["a"] and (tmp_path / "a").read_bytes() == b"A0"
    with transaction():
        write_bytes(tmp_path / "a", b"A2")
    assert sorted(os.listdir(tmp_path)) == ["a"] and (tmp_path / "a").read_bytes() == b"A2"


def test_8_inspect_escapes_control_characters_from_the_log(tmp_path):
    """Case 8: a NAMED_VALUE_FLOAT name with a terminal escape, CR and LF is shown escaped."""
    import struct

    from pymavlink.dialects.v20 import common as mavlink

    data = (FIXTURES / "single-l1.0-mp0.2.tlog").read_bytes()
    stamp = struct.unpack(">Q", data[:8])[0]
    msg = mavlink.MAVLink_named_value_float_message(1000, b"\x1b[2J\rX\n", 0.5)
    (tmp_path / "evil.tlog").write_bytes(struct.pack(">Q", stamp + 1000) + msg.pack(mavlink.MAVLink(None, 1, 1)) + data)
    r = run_cli_here("ingest", "--inspect", tmp_path / "evil.tlog")
    assert "\x1b" not in r.stderr and "\r" not in r.stderr
    assert "NAMED_VALUE_FLOAT \\x1b[2J\\rX\\n" in r.stderr
    from payloadctl.cli.common import printable

    assert printable("a\x1b]0;title\x07b\u009b") == "a\\x1b]0;title\\x07b\\x9b"


def test_10_unbounded_options_are_refused_up_front(work, tmp_path, monkeypatch, capsys):
    """Case 10: ingest --ts 1e-7, predict --rollouts 1000000 and a model too large for a
    controller are refused before any work."""
    r = run_cli_here("ingest", work / "raw.ulg", "--profile", work / "prof.toml", "-o", tmp_path / "f.parquet", "--ts", "1e-7", check=2)
    assert "below 0.001 s" in r.stderr
    r = run_cli_here("predict", work / "m.json", work / "t.parquet", "--rollouts", "1000000", check=2)
    assert "--rollouts" in r.stderr
    from payloadctl.logs.resample import make_grid

    with pytest.raises(Exception, match="more than"):
        make_grid(0.0, 1e6, 0.001)
    # the state-size limit is checked on the model file, before the design (in-process, a small limit)
    from payloadctl import cli
    from payloadctl.control import document

    monkeypatch.setitem(document.HARD_LIMITS, "states_max", 5)
    with pytest.raises(SystemExit) as exit_info:
        cli.main(["export-mpc", str(work / "m.json"), "-o", str(tmp_path / "c.json"), "--stabilise", "--control-model", "identified"])
    assert exit_info.value.code == 3 and "more than a controller may (5)" in capsys.readouterr().err
    assert not (tmp_path / "c.json").exists()


def _processed_csv(path: Path, time) -> Path:
    import numpy as np

    cols = ["angle.x", "angle.y", "vel.x", "vel.y", "vel.z", "vel_sp.x", "vel_sp.y", "vel_sp.z",
            "acc_sp.x", "acc_sp.y", "acc_sp.z"]
    rows = ["time," + ",".join(cols)]
    for k, t in enumerate(time):
        rows.append(f"{float(t)!r}," + ",".join(f"{0.1 * np.sin(0.1 * k + j):.6f}" for j in range(len(cols))))
    path.write_text("\n".join(rows) + "\n")
    return path


@pytest.mark.parametrize("edit, message", [
    (lambda t: t[::-1].copy(), "does not increase strictly"),
    (lambda t: __import__("numpy").insert(t, 50, t[50]), "does not increase strictly"),
    (lambda t: t + __import__("numpy").random.default_rng(0).uniform(-0.004, 0.004, len(t)), "not a uniform grid"),
])
def test_11_thesis_csv_time_column_must_be_strictly_increasing_and_uniform(tmp_path, edit, message):
    import numpy as np

    good = _processed_csv(tmp_path / "good.csv", 372.38 + 0.03 * np.arange(200))
    run_cli_here("ingest", good, "--format", "thesis-csv", "-o", tmp_path / "good.parquet")
    bad = _processed_csv(tmp_path / "bad.csv", edit(372.38 + 0.03 * np.arange(200)))
    r = run_cli_here("ingest", bad, "--format", "thesis-csv", "-o", tmp_path / "bad.parquet", check=3)
    assert message in r.stderr and not (tmp_path / "bad.parquet").exists()


def _rewrite_table(src: Path, dst: Path, vn_scale: float, reseal: bool) -> None:
    """The table with vn scaled, its Parquet metadata kept (or its content checksum recomputed)."""
    import json

    import pyarrow as pa
    import pyarrow.parquet as pq

    from payloadctl.store.flight import content_checksum

    table = pq.read_table(src)
    vn = pa.array(table.column("vn").to_numpy() * vn_scale)
    table = table.set_column(table.schema.get_field_index("vn"), table.schema.field("vn"), vn)
    meta = json.loads(table.schema.metadata[b"payloadctl"])
    if reseal:
        data = {n: table.column(n).to_numpy() for n in table.column_names}
        body = {k: v for k, v in meta.items() if k not in ("schema", "schema_version", "units")}
        meta["content_sha256"] = content_checksum(data, body)
    pq.write_table(table.replace_schema_metadata({b"payloadctl": json.dumps(meta).encode()}), dst)


def test_11_flight_tables_carry_a_content_checksum_and_physical_ranges(tmp_path):
    """Case 11: an edited table (valid Parquet) fails its checksum; velocities of 1e307 m/s with a
    recomputed checksum fail the physical-range check; smooth refuses both (exit 3)."""
    src = FIXTURES / "single-l1.0-mp0.2.parquet"
    _rewrite_table(src, tmp_path / "edited.parquet", 1.001, reseal=False)
    r = run_cli_here("smooth", tmp_path / "edited.parquet", "-o", tmp_path / "s.parquet", check=3)
    assert "content checksum mismatch" in r.stderr
    _rewrite_table(src, tmp_path / "huge.parquet", 1e307, reseal=True)
    r = run_cli_here("fit-dmdc", tmp_path / "huge.parquet", "-o", tmp_path / "m.json", "-q", "2", "-p", "2", check=3)
    assert "column vn holds" in r.stderr and "physical range" in r.stderr
    _rewrite_table(src, tmp_path / "same.parquet", 1.0, reseal=True)  # the rewrite itself is faithful
    run_cli_here("smooth", tmp_path / "same.parquet", "-o", tmp_path / "s.parquet")
    flipped = bytearray(src.read_bytes())
    for k in range(100):
        flipped[4000 + 37 * k] ^= 0xFF
    (tmp_path / "flipped.parquet").write_bytes(bytes(flipped))
    r = run_cli_here("smooth", tmp_path / "flipped.parquet", "-o", tmp_path / "s2.parquet", check=3)
    assert not (tmp_path / "s2.parquet").exists()


def test_15_run_controller_opens_a_serial_link(tmp_path):
    """Case 15: a serial device (here a pseudo-terminal) is a valid --connect (pyserial installed):
    the runner opens it and waits for PX4, then stops on the connect timeout (exit 3), not on an import error."""
    import pty

    controller, device = _controller_file(tmp_path), None
    master, slave = pty.openpty()
    try:
        device = os.ttyname(slave)
        r = run_cli("run-controller", controller, "--connect", device, "--connect-timeout", "1", check=3)
        assert "no heartbeat and measurements" in r.stderr
    finally:
        os.close(master)
        os.close(slave)


def test_15_debug_works_after_the_command(tmp_path):
    r = run_cli("simulate", "-o", "/proc/x.parquet", "--duration", "1", "--debug", check=False, cwd=tmp_path)
    assert r.code != 0 and "Traceback" in r.stderr and "No such option" not in r.stderr


def test_15_truncated_tlog_is_warned_about(tmp_path):
    data = (FIXTURES / "single-l1.0-mp0.2.tlog").read_bytes()
    (tmp_path / "cut.tlog").write_bytes(data[:-7])
    r = run_cli_here("ingest", tmp_path / "cut.tlog", "-o", tmp_path / "cut.parquet")
    assert "not a whole MAVLink message" in r.stderr
    assert "not a whole" not in run_cli_here("ingest", "--inspect", FIXTURES / "single-l1.0-mp0.2.tlog").stderr


def test_15_a_fifo_input_is_refused_instead_of_blocking(tmp_path):
    os.mkfifo(tmp_path / "pipe")
    for args in (["smooth", "pipe", "-o", "s.parquet"], ["run-controller", "pipe"],
                 ["estimate-length", FIXTURES / "single-l1.0-mp0.2.parquet", "--profile", "pipe"]):
        proc = start_cli(*args, cwd=tmp_path)
        out, err = proc.communicate(timeout=30)
        assert proc.returncode == 2 and "not a regular file" in err


def test_15_output_onto_a_symlink_writes_through_it(work, tmp_path):
    (tmp_path / "real.parquet").write_bytes(b"old")
    os.symlink("real.parquet", tmp_path / "link.parquet")
    run_cli_here("smooth", work / "t.parquet", "-o", tmp_path / "link.parquet")
    assert (tmp_path / "link.parquet").is_symlink() and os.readlink(tmp_path / "link.parquet") == "real.parquet"
    assert (tmp_path / "real.parquet").read_bytes()[:4] == b"PAR1"


def test_15_a_search_input_named_pooled_keeps_its_own_rows(work, tmp_path):
    import shutil

    import pyarrow.parquet as pq

    shutil.copy(work / "t.parquet", tmp_path / "pooled.parquet")
    shutil.copy(FIXTURES / "double-l1.0-0.6.parquet", tmp_path / "other.parquet")
    run_cli_here("search", tmp_path / "pooled.parquet", tmp_path / "other.parquet", "-o", tmp_path / "s.parquet",
                 "--method", "dmdc", "--delays", "2:3", "--rank", "2:3", "--test-seconds", "20", "--horizon-seconds", "5",
                 "--train-seconds", "5", "--select-on", "test")
    flights = pq.read_table(tmp_path / "s.parquet").column("flight").to_pylist()
    assert set(flights) == {str(tmp_path / "pooled.parquet"), str(tmp_path / "other.parquet"), "pooled"}
    assert flights.count("pooled") == flights.count(str(tmp_path / "other.parquet"))


def test_15_short_option_p_means_rank_only():
    """-p is fit's rank (the thesis's p); the profile is --profile everywhere."""
    assert "No such option: -p" in run_cli_here("ingest", "x.ulg", "-p", "prof.toml", "-o", "x.parquet", check=2).stderr
    assert "-p" in run_cli_here("fit-dmdc", "--help").stdout


def test_16_a_dropout_in_an_optional_column_is_kept_in_the_metadata_not_refused(tmp_path):
    """Case 16: a 1.7 s hover-thrust dropout leaves hover_thrust empty (NaN) there, listed in
    meta["dropouts"] with a warning, and a swing-only stage runs; the same gap in a column asked
    for with --columns is still refused; a window starting 0.3 s before the data is clipped."""
    import numpy as np

    from ingest_logs import signals, write_tlog
    from payloadctl.store.flight import read_flight

    sig = signals(rate=25.0)
    write_tlog(tmp_path / "hover.tlog", sig, hover_drop=(110.0, 111.7))
    r = run_cli_here("ingest", tmp_path / "hover.tlog", "-o", tmp_path / "f.parquet", "--json")
    assert "hover_thrust left empty (NaN)" in r.stderr
    flight = read_flight(tmp_path / "f.parquet")
    (drop,) = flight.meta["dropouts"]
    assert drop["columns"] == ["hover_thrust"] and drop["start_s"] < 110.0 < 111.7 < drop["end_s"]
    t, hover = flight.data["time"].to_numpy(), flight.data["hover_thrust"].to_numpy()
    assert np.all(np.isnan(hover[(t > 110.0) & (t < 111.65)])) and np.isfinite(hover[t < 109.9]).all()
    assert np.isfinite(flight.data["swing_n"]).all() and flight.meta["gaps"] == []
    run_cli_here("smooth", tmp_path / "f.parquet", "-o", tmp_path / "s.parquet")
    length = run_cli_here("estimate-length", tmp_path / "s.parquet", "--profile", ROOT / "examples" / "honeybee.toml",
                          "--json").json()
    assert length["effective_length_m"] > 0
    r = run_cli_here("ingest", tmp_path / "hover.tlog", "-o", tmp_path / "g.parquet", "--columns", "vn,hover_thrust", check=3)
    assert "longer than the largest gap interpolated" in r.stderr
    first = float(sig["time"][0])
    r = run_cli_here("ingest", tmp_path / "hover.tlog", "-o", tmp_path / "w.parquet", "--start", first - 0.3, "--end", first + 5)
    assert f"window start {first - 0.3:.3f} s clipped to {first:.3f} s" in r.stderr
    assert read_flight(tmp_path / "w.parquet").data["time"].iloc[0] == pytest.approx(first)


def test_6_an_interrupt_inside_a_critical_section_waits_for_its_end(tmp_path):
    """A signal's Python handler can run at any bytecode (the kernel may deliver the signal to any
    thread, so masking it is not enough): inside a temporary file's creation, a commit or a
    rollback the interrupt is held and raised when the section ends."""
    from payloadctl.errors import Interrupted
    from payloadctl.store import atomic

    reached = []
    with pytest.raises(Interrupted):
        with atomic._critical_section():
            atomic.interrupt(Interrupted(signal.SIGTERM))
            reached.append("after the interrupt")
    assert reached == ["after the interrupt"]
    with pytest.raises(Interrupted):
        atomic.interrupt(Interrupted(signal.SIGTERM))  # outside a section: at once
