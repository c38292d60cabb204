"""The compiled kernels (native.c): built once with the system C compiler, loaded with ctypes.

The search's rollout scores and spectral radii (search.kernels) and the rows refinement's
rollouts and Jacobian (fast_rollout) run in one small shared library, compiled at first use
(about 2 s, announced in one line) into a cache directory beside the package (its __pycache__,
else ~/.cache/payloadctl; PAYLOADCTL_NATIVE_DIR overrides both), keyed on the source, the
compiler and its flags and the CPU (a changed source builds anew); every later process loads it
in a millisecond. PAYLOADCTL_NATIVE=0 turns the library off. Calls release the GIL and spread over `threads()` OpenMP
threads. Without a working compiler, `load()` returns None and every caller runs its numpy
reference instead (slower, same results to rounding).
"""

from __future__ import annotations

import ctypes
import hashlib
import os
import shutil
import subprocess
import sys
import tempfile
import threading
import time
from contextlib import contextmanager
from pathlib import Path

SOURCE = Path(__file__).with_name("native.c")
#: IEEE arithmetic (no -ffast-math); contraction into FMA, and the source's omp simd reductions
FLAGS = ("-O3", "-march=native", "-fopenmp", "-fPIC", "-shared", "-std=gnu11", "-ffp-contract=fast")
#: the one announcement of a build (docs/api.md)
FIRST_BUILD = "compiling the kernels (C, first run only: a few seconds; cached on disk for every later run)"

_P = ctypes.c_void_p
_I = ctypes.c_int64
_SIGNATURES = {
    "rollout_score": (ctypes.c_double, [_P, _I, _I, _I, _P, _P, _P, _I, _I, _P, _P, _P, _P]),
    "score_rows": (None, [_P, _P, _P, _P, _I, _I, _P, _P, _P, _I, _P, _P, _P, _I, _I, _P, ctypes.c_int, _P, _P, _P,
                          ctypes.c_int]),
    "polynomial_radius": (ctypes.c_double, [_P, _I, _I, _I, ctypes.c_int, _P, _P]),
    "delay_rollouts": (None, [_P, _P, _I, _I, _I, _P, _P, _I, _I, _P, ctypes.c_int]),
    "row_normal_equations": (None, [_P, _P, _I, _I, _I, _I, _P, _P, _P, _P, _P, _P, _I, _I, _P, _P, ctypes.c_int]),
}

_state: dict = {}
_local = threading.local()


def cores() -> int:
    """The threads the kernels may use in all (default: the cores this process may run on)."""
    if "threads" not in _state:
        _state["threads"] = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1
    return _state["threads"]


def threads() -> int:
    """How many threads a kernel call uses: cores(), or within `sharing` this thread's current share."""
    share = getattr(_local, "share", None)
    return max(1, int(share[0])) if share is not None else cores()


def set_threads(n: int) -> None:
    """Let every later kernel call use `n` threads (at least 1)."""
    _state["threads"] = max(1, int(n))


@contextmanager
def sharing(share: list):
    """Within this context, the kernels called from this thread use share[0] threads, read at each
    call (a thread pool's share of the cores, which the pool raises as its other work ends)."""
    before = getattr(_local, "share", None)
    _local.share = share
    try:
        yield
    finally:
        _local.share = before


def parallel_map(tasks: list, on_done=None) -> list:
    """[task() for task in tasks], on up to threads() threads, each task with its share of the
    kernels' threads (raised as the others end); the kernels and LAPACK release the GIL, so one
    task's Python work overlaps another's kernels. Tasks must not depend on each other.
    `on_done(i, result)` is called as task i ends, one call at a time."""
    total, lock = threads(), threading.Lock()
    if total < 2 or len(tasks) < 2:
        results = []
        for i, task in enumerate(tasks):
            results.append(task())
            if on_done is not None:
                on_done(i, results[-1])
        return results
    from concurrent.futures import ThreadPoolExecutor

    left, share = [len(tasks)], [max(1, total // len(tasks))]

    def shared(i):
        done = False
        try:
            with sharing(share):
                result = tasks[i]()
            done = True
            return result
        finally:
            with lock:
                left[0] -= 1
                share[0] = max(1, total // max(1, left[0]))
                if done and on_done is not None:
                    on_done(i, result)

    with ThreadPoolExecutor(min(total, len(tasks))) as pool:
        return list(pool.map(shared, range(len(tasks))))


def _compiler() -> str | None:
    return os.environ.get("CC") or shutil.which("gcc") or shutil.which("cc")


def _key(compiler: str) -> str:
    """Hash of the source, the compiler and its flags, and the CPU (-march=native code is the CPU's)."""
    h = hashlib.sha256(SOURCE.read_bytes())
    h.update(repr((compiler, FLAGS, sys.platform)).encode())
    try:
        with open("/proc/cpuinfo") as f:
            h.update(next((line for line in f if line.startswith("flags")), "").encode())
    except OSError:
        pass
    return h.hexdigest()[:16]


def _folders() -> list[Path]:
    """Where the build may be: PAYLOADCTL_NATIVE_DIR alone when set, else the package's __pycache__
    (as numba's cache), else the user's cache folder (a read-only install)."""
    if os.environ.get("PAYLOADCTL_NATIVE_DIR"):
        return [Path(os.environ["PAYLOADCTL_NATIVE_DIR"])]
    folders = [SOURCE.parent / "__pycache__"]
    try:
        folders.append(Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "payloadctl")
    except RuntimeError:  # no home folder
        pass
    return folders


def library_path() -> Path | None:
    """Where the built library of the current source is (None: not built yet, or no compiler)."""
    compiler = _compiler()
    if compiler is None:
        return None
    name = f"native-{_key(compiler)}.so"
    return next((folder / name for folder in _folders() if (folder / name).is_file()), None)


def _build(compiler: str, announce) -> Path | None:
    """Compile native.c into the first writable cache folder (atomically: a temporary file renamed)."""
    name = f"native-{_key(compiler)}.so"
    announce(FIRST_BUILD)
    for folder in _folders():
        try:
            folder.mkdir(parents=True, exist_ok=True)
            fd, tmp = tempfile.mkstemp(suffix=".so", dir=folder)
            os.close(fd)
        except OSError:
            continue
        try:
            try:
                done = subprocess.run([compiler, *FLAGS, str(SOURCE), "-o", tmp, "-lm"], capture_output=True, text=True)
            except OSError as exc:  # no such compiler
                _state["error"] = [str(exc)]
                return None
            if done.returncode != 0:
                _state["error"] = done.stderr.strip().splitlines()[-1:] or ["compiler failed"]
                return None
            os.replace(tmp, folder / name)
            return folder / name
        finally:
            if os.path.exists(tmp):
                os.unlink(tmp)
    return None


def load(announce=None):
    """The loaded library (ctypes.CDLL with typed functions), building it first if needed; None when
    it cannot be built (no C compiler, or the build failed): callers then run their numpy reference.
    `announce` gets the build's one line (default: the "payloadctl" logger's warning)."""
    if "lib" in _state:
        return _state["lib"]
    lib = None
    if os.environ.get("PAYLOADCTL_NATIVE", "1") != "0":
        compiler = _compiler()
        path = library_path()
        if announce is None:
            import logging

            announce = logging.getLogger("payloadctl").warning
        if path is None and compiler is not None:
            path = _build(compiler, announce)
        if path is not None:
            # idle kernel threads sleep instead of spinning on the core the Python work between
            # kernel calls needs (read when OpenMP starts, so before the library's first load)
            os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
            try:
                lib = ctypes.CDLL(str(path))
            except OSError as exc:
                _state["error"] = [str(exc)]
                lib = None
        if lib is not None:
            for fname, (restype, argtypes) in _SIGNATURES.items():
                f = getattr(lib, fname)
                f.restype, f.argtypes = restype, argtypes
        else:
            why = "; ".join(_state.get("error", ["no C compiler (gcc, cc or $CC) found"]))
            announce(f"the compiled kernels could not be built ({why}): the numpy references run instead, "
                     "tens of times slower")
    _state["lib"] = lib
    return lib


def build_seconds(announce=None) -> float:
    """Load the library (building it the first time); the seconds it took (0 when already loaded)."""
    if "lib" in _state:
        return 0.0
    t0 = time.perf_counter()
    load(announce)
    return time.perf_counter() - t0


def ptr(a) -> int:
    """The data address of a C-contiguous numpy array (the caller keeps the array alive)."""
    return a.ctypes.data
