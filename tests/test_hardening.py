"""Hardening (issue 15): inputs never destroyed, interrupts honest, controllers signed and
checked for meaning, nonsense refused. Each test names the numbered case it covers."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from conftest import FIXTURES, ROOT, run_cli


def start_cli(*args, cwd) -> subprocess.Popen:
    env = {**os.environ, "PYTHONPATH": str(ROOT), "COLUMNS": "120"}
    return subprocess.Popen([sys.executable, "-m", "payloadctl", *map(str, args)], cwd=cwd, env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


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
    on stderr, no output and no temporary file."""
    proc = start_cli("simulate", "-o", "out.parquet", "--duration", "3000", cwd=tmp_path)
    assert wait_for(lambda: handlers_installed(proc.pid))
    time.sleep(0.3)
    proc.send_signal(sig)
    out, err = proc.communicate(timeout=60)
    assert proc.returncode == 128 + sig
    assert out == "" and err.strip().splitlines() == [f"payloadctl: interrupted by {signal.Signals(sig).name} (no output written)"]
    assert os.listdir(tmp_path) == []


def test_6_sigterm_during_the_write_leaves_no_temporary_file(tmp_path):
    """Case 6: SIGTERM while the output's temporary file is being written: it is removed, no output."""
    proc = start_cli("simulate", "-o", "out.ulg", "--duration", "1500", cwd=tmp_path)
    assert wait_for(lambda: any(n.endswith(".tmp") for n in os.listdir(tmp_path)) or proc.poll() is not None, step=0.001)
    assert proc.poll() is None, "the write finished before the signal could be sent"
    proc.send_signal(signal.SIGTERM)
    out, err = proc.communicate(timeout=60)
    assert proc.returncode == 143, err
    assert os.listdir(tmp_path) == []


def test_6_sigterm_on_search_with_workers_ends_the_workers(tmp_path):
    """Case 6: SIGTERM on `search -j 2` terminates its worker processes and writes nothing."""
    proc = start_cli("search", FIXTURES / "single-l1.0-mp0.2.parquet", "-o", "s.parquet", "--method", "dmdc",
                     "-j", "2", "--test-seconds", "20", "--horizon-seconds", "5", "--train-seconds", "30",
                     "--delays", "2:200", cwd=tmp_path)
    assert wait_for(lambda: len(children(proc.pid)) >= 3 or proc.poll() is not None)  # resource tracker + 2 workers
    kids = children(proc.pid)
    proc.send_signal(signal.SIGTERM)
    proc.communicate(timeout=60)
    assert proc.returncode == 143
    assert wait_for(lambda: not any(Path(f"/proc/{k}").exists() for k in kids), timeout=10)
    assert os.listdir(tmp_path) == []


@pytest.fixture(scope="module")
def work(tmp_path_factory):
    """A folder with a log, a profile, a table and a model (copies: the tests try to overwrite them)."""
    import shutil

    folder = tmp_path_factory.mktemp("inputs")
    shutil.copy(FIXTURES / "single-l1.0-mp0.2.ulg", folder / "raw.ulg")
    shutil.copy(ROOT / "examples" / "honeybee.toml", folder / "prof.toml")
    shutil.copy(FIXTURES / "single-l1.0-mp0.2.parquet", folder / "t.parquet")
    run_cli("fit-dmdc", "t.parquet", "-o", "m.json", "-q", "3", "-p", "4", "--test-seconds", "20", cwd=folder)
    os.symlink("raw.ulg", folder / "link.ulg")
    os.link(folder / "raw.ulg", folder / "hard.ulg")
    return folder


SAME_PATH_CASES = {
    "ingest -o log": ["ingest", "raw.ulg", "-o", "raw.ulg"],
    "ingest -o symlink to log": ["ingest", "raw.ulg", "-o", "link.ulg"],
    "ingest -o hard link to log": ["ingest", "raw.ulg", "-o", "hard.ulg"],
    "ingest -o profile": ["ingest", "raw.ulg", "-p", "prof.toml", "-o", "prof.toml"],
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
}


@pytest.mark.parametrize("args", SAME_PATH_CASES.values(), ids=SAME_PATH_CASES.keys())
def test_3_an_output_naming_an_input_is_refused_before_any_work(work, args):
    """Case 3: an output that resolves to an input (or to another output) is a usage error (exit 2),
    and the input is left byte-identical."""
    before = {p.name: p.read_bytes() for p in work.iterdir() if p.is_file()}
    r = run_cli(*args, check=2, cwd=work)
    assert "refusing to overwrite" in r.stderr or "name the same file" in r.stderr or "names a file" in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1
    assert {p.name: p.read_bytes() for p in work.iterdir() if p.is_file()} == before
