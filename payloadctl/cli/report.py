"""`payloadctl report`: the whole pipeline with its defaults on each flight, one page per flight.

Each stage is the single command itself, run in this process with its own arguments (so the
artefacts are the ones the single commands write, and the page's provenance lists the
commands that rebuild them); the report then reads the artefacts back and renders the page."""

from __future__ import annotations

import contextlib
import gc
import io
import json
import math
import os
import shlex
import sys
import time
import traceback
from pathlib import Path

import typer

from ..errors import DataError, PayloadctlError
from .app import app
from .common import JSON_OPTION, emit, err_console, input_path, positive, progress, reads, writes

from .report_files import ARTEFACTS, CURVE_ACCELS, EXTRA

#: the closed-loop check flown in simulation: 40 s of 2-3 m/s steps (seed 7), then the disturbance scenario
STEPS = ("--duration", "40", "--seed", "7", "--min-step", "2", "--max-step", "3")
COMPARE = "pid,zv,zvd"
ATTITUDE = ("qw", "qx", "qy", "qz")
NO_PLANT = "needs estimate-mass and estimate-length (the plant the estimates describe)"
#: ingest's error where a log cannot be segmented (logs/segment.py)
SEGMENT_ERROR = "automatic segmentation"
#: the cores this process may run on: -j's default
CORES = len(os.sched_getaffinity(0))


@app.command("report")
def report_command(
    flights: list[Path] = reads(typer.Argument(..., help="Flight log(s): any format ingest reads (PX4 .ulg, .tlog, .bin, .mcap, ulog2csv, a thesis processed.csv).")),
    profile: Path = reads(typer.Option(..., "--profile", help="Vehicle profile (.toml): vehicle mass [kg], swing sensor (source \"none\": the swing is estimated), thrust model.", dir_okay=False)),
    reference: Path = reads(typer.Option(None, "--reference", help="No-load flight log (or its flight table .parquet) of the same vehicle: the bare hover thrust for the payload mass. Default: the profile's hover_thrust_noload.")),
    known_mass: float = typer.Option(None, "--known-mass", help="Known payload mass [kg]: the mass estimate's error is reported beside it."),
    output: Path = writes(typer.Option(Path("report"), "-o", "--output", help="Folder to write: DIR/<flight>/ with every stage's artefact, report.json and report.html; DIR/index.html for several flights.", file_okay=False), folder=True),
    fmt: str = typer.Option(None, "--format", "-f", help="Log format of every FLIGHT (as ingest --format; default: detected from content)."),
    jobs: int = typer.Option(CORES, "--jobs", "-j", min=1, show_default=False, help=f"Cores the report may use, as make -j: several flights across that many worker processes (the largest logs first), one flight's closed-loop simulations in that many processes and its compiled kernels on that many threads; 1: this process alone on one core, one stage after another (default: this machine's cores, {CORES})."),
    scheduler: str = typer.Option(None, "--scheduler", help="Dask scheduler ADDRESS (or 'local' for a LocalCluster of --jobs workers), one flight per task (pip install 'payloadctl[distributed]')."),
    reuse: bool = typer.Option(False, "--reuse", help="Keep each stage whose artefacts in DIR/<flight>/ are all newer than its inputs, as make does (the Makefile's `make report` chain); default: rerun every stage."),
    as_json: bool = JSON_OPTION,
) -> None:
    """Run ingest, estimate-mass, estimate-swing, smooth, estimate-length, search, predict,
    export-mpc, export-shaper and a closed-loop simulate with their defaults on each flight
    (and export-mpc at --reference-accel 0.4 and 1.6 m/s^2 flown on the same steps: the
    swing-vs-rise curve), and write one self-contained page per flight (report.html) with its numbers (report.json).

    A failed stage does not stop the others that do not need it: the page shows it with its
    one-line error and the exit code is 3 (2 for a usage error). Same inputs, same bytes."""
    from ..store.profile import read_profile

    positive({"--known-mass": known_mass})
    for path in [*flights, profile, reference]:
        if path is not None:
            input_path(path)
    read_profile(profile)  # a broken profile stops the report before any work, naming the file
    names = flight_names(flights)
    output.mkdir(parents=True, exist_ok=True)
    jobs_list = [{"log": str(Path(f).resolve()), "profile": str(profile.resolve()),
                  "reference": str(reference.resolve()) if reference is not None else None,
                  "known_mass": known_mass, "format": fmt, "reuse": reuse, "folder": str((output / n).resolve()), "name": n}
                 for f, n in zip(flights, names)]
    docs = _run_all(jobs_list, jobs, scheduler, quiet=as_json)
    if len(docs) > 1:
        from ..report.page import render_index
        from ..store.atomic import transaction, write_bytes

        with transaction():
            write_bytes(output / "index.html", render_index(docs).encode())
    failed = [(d["name"], s) for d in docs for s in d["stages"] if s["status"] == "failed"]
    summary = {"output": str(output), "index": str(output / "index.html") if len(docs) > 1 else None,
               "flights": [{"name": d["name"], "page": str(output / d["name"] / "report.html"),
                            "report": str(output / d["name"] / "report.json"),
                            "verdict": (d.get("controller") or {}).get("verdict", {}).get("decision"),
                            "stage_seconds": d["stage_seconds"],
                            "failed": [s["name"] for s in d["stages"] if s["status"] == "failed"]} for d in docs]}
    lines = [f"{f['page']}: {f['verdict'] or 'no verdict'}" + (f" ({len(f['failed'])} stage(s) failed)" if f["failed"] else "")
             for f in summary["flights"]]
    emit(summary, as_json, "\n".join(lines))
    for name, s in failed:
        err_console.print(f"payloadctl: error: {name}: {s['name']} failed: {s['error']}", markup=False, highlight=False,
                          soft_wrap=True)
    if failed:
        raise typer.Exit(2 if all(s["exit_code"] == 2 for _, s in failed) else 3)


def flight_names(flights: list[Path]) -> list[str]:
    """A folder name per flight: the file's stem, or parent-stem where stems repeat (processed.csv)."""
    stems = [Path(f).stem for f in flights]
    names = [s if stems.count(s) == 1 else f"{Path(f).resolve().parent.name}-{s}" for f, s in zip(flights, stems)]
    for i, n in enumerate(names):
        if names.count(n) > 1:
            names[i] = f"{n}-{i + 1}"
    return names


def _run_all(jobs_list: list[dict], jobs: int, scheduler: str | None, quiet: bool) -> list[dict]:
    """Every flight's report, in order: here, in worker processes or on a Dask cluster, with a
    progress line per flight (stage by stage where the flights run in processes of this machine)."""
    bar = progress(disable=quiet and not err_console.is_terminal)
    with bar:
        tasks = {j["name"]: bar.add_task(f"{j['name']}: waiting", total=len(STAGE_ORDER), rate="") for j in jobs_list}

        def on_event(name, stage, done):
            bar.update(tasks[name], description=f"{name}: {stage}", completed=done)

        if scheduler is not None:
            return _run_dask([{**j, "threads": 1} for j in jobs_list], jobs, scheduler, on_event)
        if jobs == 1 or len(jobs_list) == 1:  # here: one flight's closed-loop stages in a stage pool of `jobs`
            # workers, its compiled kernels on `jobs` threads (-j 1: one core)
            return [run_flight({**j, "stage_workers": jobs, "threads": jobs}, on_event) for j in jobs_list]
        return _run_processes(jobs_list, jobs, on_event)


def _run_processes(jobs_list, jobs, on_event) -> list[dict]:
    """The flights across `jobs` worker processes (no stage pool inside them), the largest logs
    first so that a long flight does not run alone at the end, and the no-load reference flight
    itself (if reported) last, as its payload stages end at once; the documents in `jobs_list`'s order."""
    import concurrent.futures as cf
    import multiprocessing as mp
    import queue as queue_module

    workers = min(jobs, len(jobs_list))
    threads = jobs // workers  # fewer flights than processes: the compiled kernels on the spare cores
    largest_first = sorted(range(len(jobs_list)), key=lambda i: (jobs_list[i]["log"] == jobs_list[i]["reference"],
                                                                 -os.path.getsize(jobs_list[i]["log"])))
    context = mp.get_context("spawn")
    with context.Manager() as manager:
        events = manager.Queue()
        with cf.ProcessPoolExecutor(max_workers=workers, mp_context=context, initializer=_worker_init) as pool:
            futures = {i: pool.submit(run_flight, {**jobs_list[i], "threads": threads}, None, events) for i in largest_first}
            while not all(f.done() for f in futures.values()):
                try:
                    on_event(*events.get(timeout=0.2))
                except queue_module.Empty:
                    pass
            return [futures[i].result() for i in range(len(jobs_list))]


def _worker_init() -> None:
    import signal

    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C reaches the whole group: the parent ends the workers


def _run_dask(jobs_list, jobs, scheduler, on_event) -> list[dict]:
    try:
        from dask.distributed import Client, LocalCluster
    except ImportError:  # pragma: no cover - depends on the install
        raise DataError("a Dask scheduler needs dask.distributed: pip install 'payloadctl[distributed]'") from None
    cluster = None
    if scheduler == "local":
        cluster = LocalCluster(n_workers=max(1, jobs), threads_per_worker=1, processes=True, dashboard_address=None,
                               silence_logs=40)
        client = Client(cluster)
    else:
        try:
            client = Client(scheduler, timeout=10)
        except (OSError, TimeoutError) as exc:
            raise DataError(f"cannot reach the Dask scheduler at {scheduler}: {exc}") from None
    try:
        futures = [client.submit(run_flight, j, None, None, pure=False) for j in jobs_list]
        docs = []
        for j, future in zip(jobs_list, futures):
            docs.append(future.result())
            on_event(j["name"], "done", len(STAGE_ORDER))
        return docs
    finally:
        client.close()
        if cluster is not None:
            cluster.close()


STAGE_ORDER = ("ingest", "ingest reference", "estimate-mass", "estimate-swing", "smooth", "estimate-length", "search",
               "predict", "predict white box", "baseline", "export-mpc", "export-shaper", "simulate steps",
               "simulate disturbance", *(f"{s} accel {a:g}" for a in CURVE_ACCELS for s in ("export-mpc", "simulate")),
               "page")


def run_flight(job: dict, on_event=None, events=None) -> dict:
    """One flight's stages in its folder `job["folder"]` (created), then report.json and
    report.html there; returns the report document. Progress goes to `on_event(name, stage,
    done)` here or, from a worker process, onto the `events` queue."""
    from . import register_all

    register_all()  # every command module, as the single commands are run from here
    if job.get("threads"):  # the compiled kernels on the flight's share of the cores (-j)
        import numba

        from ..models import native

        numba.set_num_threads(max(1, min(job["threads"], numba.config.NUMBA_NUM_THREADS)))
        native.set_threads(job["threads"])
    folder = Path(job["folder"])
    folder.mkdir(exist_ok=True)

    def notify(stage):
        done = STAGE_ORDER.index(stage) if stage in STAGE_ORDER else len(STAGE_ORDER)
        if on_event is not None:
            on_event(job["name"], stage, done)
        if events is not None:
            events.put((job["name"], stage, done))

    here = os.getcwd()
    os.chdir(folder)  # the stages write and name their artefacts relative to the flight's folder
    try:
        return _pipeline(job, folder, notify)
    finally:
        os.chdir(here)


class _Stages:
    """The stages run so far: status, command, one-line error and warnings. With `reuse`, a
    stage whose outputs are all newer than its inputs is kept, as make would keep it, with the
    warnings the page that made them recorded for it."""

    def __init__(self, notify, reuse: bool = False):
        self.records: list[dict] = []
        self.warnings: list[str] = []
        self.notify = notify
        self.reuse = reuse
        self.kept_warnings = _page_warnings() if reuse else []
        self.seconds: dict[str, float] = {}  # wall time per stage run (the --json summary's, never a file's)

    def ok(self, name: str) -> bool:
        return any(r["name"] == name and r["status"] in ("ok", "reused") for r in self.records)

    def skip(self, name: str, reason: str) -> None:
        self.records.append({"name": name, "status": "skipped", "error": reason, "command": ""})

    def run(self, name: str, argv: list[str], needs=(), summary_file: str | None = None) -> bool:
        """Run the single command `argv` unless a stage it needs failed; with `summary_file`
        its --json summary is kept there (atomically). Whether it succeeded."""
        missing = [n for n in needs if not self.ok(n)]
        command = "payloadctl " + shlex.join(argv)
        if summary_file:
            command += f" --json > {summary_file}"
        if missing:
            self.records.append({"name": name, "status": "skipped", "command": command,
                                 "error": f"needs {', '.join(missing)}"})
            return False
        outputs = _outputs(name, summary_file)
        if self.reused(name, argv, summary_file):
            self.records.append({"name": name, "status": "reused", "command": command})
            self.warnings += [w for w in self.kept_warnings if w.startswith(f"{name}: ")]
            return True
        self.notify(name)
        for stale in outputs:
            Path(stale).unlink(missing_ok=True)  # an earlier run's file must not stand in for this one's
        t0 = time.perf_counter()
        summary, error, code, warnings = run_command(argv, summary_file)
        self.seconds[name] = round(time.perf_counter() - t0, 3)
        self.warnings += [f"{name}: {w}" for w in warnings]
        record = {"name": name, "status": "ok" if error is None else "failed", "command": command}
        if error is not None:
            record.update(error=error, exit_code=code)
        self.records.append(record)
        return error is None

    def reused(self, name: str, argv: list[str], summary_file: str | None = None) -> bool:
        """Whether the stage would be kept as it is (`reuse`, and its outputs newer than its inputs)."""
        outputs = _outputs(name, summary_file)
        return self.reuse and _up_to_date(outputs, [a for a in argv if a not in outputs and os.path.isfile(a)])

    def to_run(self, chains: list[list[dict]]) -> bool:
        """Whether any stage of `chains` (`run_chains`') would run: not skipped, not reused."""
        return any("argv" in spec and all(self.ok(n) for n in spec.get("needs", ()))
                   and not self.reused(spec["name"], spec["argv"], spec.get("summary_file"))
                   for chain in chains for spec in chain)

    def run_chains(self, chains: list[list[dict]], pool=None, meanwhile=None):
        """Run each chain's stages in order (`run`'s keywords), the chains at once in `pool`'s worker
        processes (None: one after another here), and `meanwhile()` here in the meantime; its value.
        The records come in chain order either way. A stage's "after" names stages of other chains
        it needs: where one did not succeed, the stage is recorded skipped and its outputs removed."""
        if pool is None:
            value = meanwhile() if meanwhile else None
            results = [run_chain(None, chain, self.records, self.reuse, self.notify) for chain in chains]
        else:
            folder = os.getcwd()
            pending = [pool.apply_async(run_chain, (folder, chain, self.records, self.reuse)) for chain in chains]
            for chain in chains:
                self.notify(chain[0]["name"])
            value = meanwhile() if meanwhile else None
            results = [p.get() for p in pending]
        for chain, (records, warnings, seconds) in zip(chains, results):
            self.seconds.update(seconds)
            for spec, record in zip(chain, records):
                missing = [n for n in spec.get("after", ()) if not self.ok(n)]
                if missing:
                    if record["status"] == "ok":
                        for stale in (ARTEFACTS.get(spec["name"]), spec.get("summary_file")):
                            if stale:
                                Path(stale).unlink(missing_ok=True)
                    record = {"name": spec["name"], "status": "skipped", "command": record["command"],
                              "error": f"needs {', '.join(missing)}"}
                    warnings = [w for w in warnings if not w.startswith(f"{spec['name']}: ")]
                    self.seconds.pop(spec["name"], None)
                self.records.append(record)
            self.warnings += warnings
        return value

    def compute(self, name: str, function, needs=()):
        """Run the report's own step `function()` (no command of its own); DataError -> failed."""
        missing = [n for n in needs if not self.ok(n)]
        if missing:
            self.records.append({"name": name, "status": "skipped", "command": "", "error": f"needs {', '.join(missing)}"})
            return None
        self.notify(name)
        t0 = time.perf_counter()
        try:
            value = function()
        except PayloadctlError as exc:
            self.records.append({"name": name, "status": "failed", "command": "", "error": str(exc),
                                 "exit_code": exc.exit_code})
            return None
        self.seconds[name] = round(time.perf_counter() - t0, 3)
        self.records.append({"name": name, "status": "ok", "command": ""})
        return value


def _outputs(name: str, summary_file: str | None = None) -> list[str]:
    """The files stage `name` writes (its artefact, extra files and kept --json summary)."""
    return [o for o in (ARTEFACTS.get(name), *EXTRA.get(name, ()), summary_file) if o]


def _up_to_date(outputs: list[str], inputs: list[str]) -> bool:
    """Every output exists and is no older than every input (make's rule)."""
    if not all(os.path.isfile(o) for o in outputs):
        return False
    oldest = min(os.path.getmtime(o) for o in outputs)
    return all(os.path.getmtime(i) <= oldest for i in inputs)


def _page_warnings() -> list[str]:
    """The warnings the flight's report.json (in this folder, from the run before) lists, or none:
    a reused stage's are its own ("stage: warning"), as its outputs are."""
    from ..store.atomic import read_json

    try:
        warnings = read_json("report.json")["flight"]["warnings"]
    except (PayloadctlError, KeyError, TypeError):
        return []
    return [w for w in warnings if isinstance(w, str)]


def run_command(argv: list[str], summary_file: str | None = None) -> tuple[dict | None, str | None, int, list[str]]:
    """(--json summary, one-line error or None, exit code, warnings) of one single command run
    in this process, its outputs (and the summary in `summary_file`) in a transaction of their
    own: a failure leaves none."""
    from ..store.atomic import transaction, write_bytes
    from .common import printable

    out, err = io.StringIO(), io.StringIO()
    pinned = err_console._file  # None (rich's Console follows sys.stderr), as it must again after
    err_console.file = err
    error, code = None, 0
    try:
        with contextlib.redirect_stdout(out), transaction():
            app(args=[*argv, "--json"], standalone_mode=False)
            if summary_file:  # the bytes `COMMAND --json > FILE` leaves (the Makefile's rule)
                write_bytes(summary_file, (out.getvalue().strip().splitlines()[-1] + "\n").encode())
    except PayloadctlError as exc:
        error, code = printable(exc), exc.exit_code
    except typer.Exit as exc:
        if exc.exit_code:
            error, code = f"exit code {exc.exit_code}", exc.exit_code
    except Exception as exc:  # the CLI parser's own usage errors, or a bug: one line either way
        if hasattr(exc, "format_message") and hasattr(exc, "exit_code"):
            error, code = printable(exc.format_message()), 2
        else:
            error, code = f"internal error: {exc.__class__.__name__}: {printable(exc)}", 1
    finally:
        err_console.file = pinned
    warnings = [line.split("warning:", 1)[1].strip() for line in err.getvalue().splitlines() if "warning:" in line]
    if error is not None:
        return None, error, code, warnings
    text = out.getvalue().strip().splitlines()
    return (json.loads(text[-1]) if text else {}), None, 0, warnings


def _pipeline(job: dict, folder: Path, notify) -> dict:
    from ..store.profile import read_profile

    def rel(path):
        return None if path is None else os.path.relpath(path, folder)

    log, profile_path, reference = rel(job["log"]), rel(job["profile"]), rel(job["reference"])
    fmt = ["--format", job["format"]] if job["format"] else []
    profile = read_profile(profile_path)
    st = _Stages(notify, job.get("reuse", False))
    ingest = ["ingest", log, "--profile", profile_path, *fmt, "-o", "flight.parquet"]
    if not st.run("ingest", [*ingest[:4], "--segment", "auto", *ingest[4:]]) and SEGMENT_ERROR in st.records[-1]["error"]:
        # a log without the status topics (a thesis CSV) cannot be segmented: the whole log, said so on the page
        reason = st.records.pop()["error"]
        st.run("ingest", ingest)
        st.warnings.append(f"ingest: --segment auto impossible ({reason.split(': ', 1)[-1]}): the whole log is used")
    if reference is None:
        st.skip("ingest reference", "no --reference: the profile's hover_thrust_noload is used")
    elif reference.endswith(".parquet"):
        st.skip("ingest reference", f"--reference is a flight table ({reference})")
    else:
        st.run("ingest reference", ["ingest", reference, "--profile", profile_path, "--segment", "auto", "-o", "noload.parquet"])
    ref_table = (reference if reference is not None and reference.endswith(".parquet")
                 else "noload.parquet" if st.ok("ingest reference") else None)
    known = ["--true-mass", repr(job["known_mass"])] if job["known_mass"] is not None else []
    st.run("estimate-mass", ["estimate-mass", "flight.parquet", "--profile", profile_path,
                             *(["--reference", ref_table] if ref_table else []), *known, "-o", "mass.json"],
           needs=("ingest",))
    sensor = profile.swing_source != "none"
    table = "flight.parquet"
    columns = set(_flight_columns()) if st.ok("ingest") else set()
    mass_arg = ["--mass-estimate", "mass.json"] if st.ok("estimate-mass") else []
    if not sensor:  # no swing sensor: the estimate replaces the swing for the rest of the pipeline
        st.run("estimate-swing", ["estimate-swing", "flight.parquet", *mass_arg, "--replace", "-o", "swing.parquet"],
               needs=("ingest",))
        table = "swing.parquet"
    elif st.ok("ingest") and not set(ATTITUDE) <= columns:
        st.skip("estimate-swing", "the log has no attitude quaternion to estimate the swing from (measured swing used)")
    else:
        st.run("estimate-swing", ["estimate-swing", "flight.parquet", *mass_arg, "-o", "swing.parquet"], needs=("ingest",))
    base = ("ingest",) if sensor else ("estimate-swing",)
    st.run("smooth", ["smooth", table, "-o", "smooth.parquet"], needs=base)
    st.run("estimate-length", ["estimate-length", table, "--profile", profile_path, *mass_arg, "-o", "length.json"],
           needs=base)
    st.run("search", ["search", "smooth.parquet", "--method", "dmdc", "-o", "search.parquet", "--model", "model.json"],
           needs=("smooth",))
    workers = job.get("stage_workers", 1)
    # started now (its workers' imports overlap the stages before) unless a Make re-run may reuse every stage it runs
    pools = [stage_pool(workers) if workers >= 2 and not st.reuse else None]
    try:
        return _after_search(job, st, profile, profile_path, table, sensor, notify, pools, workers)
    finally:
        if pools[0] is not None:
            _close_stage_pool(pools[0], failed=sys.exc_info()[1] is not None)
            del pools[0]  # its queues' semaphores released now (the CLI ends with os._exit, without teardown):
            if sys.exc_info()[1] is not None:  # an error's or interrupt's traceback would keep them referenced
                traceback.clear_frames(sys.exc_info()[1].__traceback__)
            gc.collect()


def _after_search(job, st, profile, profile_path, table, sensor, notify, pools, workers) -> dict:
    """The stages after search, the closed-loop ones in the stage pool `pools[0]` (started here
    where it is None, `workers` >= 2 and a stage must run), then the page."""
    st.run("predict", ["predict", "model.json", "smooth.parquet", "-o", "prediction.parquet"], needs=("search",))
    predicted = _prediction_meta() if st.ok("predict") else None
    starts = ["--start-seconds", ",".join(f"{s:g}" for s in predicted["starts_s"])] if predicted else []
    st.run("predict white box", ["predict", "--whitebox", "--mass-estimate", "mass.json", "--length-estimate", "length.json",
                                 *starts, "smooth.parquet", "-o", "prediction-whitebox.parquet"],
           needs=("smooth", "estimate-mass", "estimate-length"))
    baseline = st.compute("baseline", lambda: _baseline(predicted), needs=("predict",))
    swing_estimator = ["--swing-estimator", "swing.parquet"] if not sensor and st.ok("estimate-swing") else []
    fallback = (["--mass-estimate", "mass.json", "--length-estimate", "length.json"]
                if st.ok("estimate-mass") and st.ok("estimate-length") else [])  # the white-box MPC where the model gives none
    export = ["export-mpc", "model.json", *swing_estimator, *fallback]
    st.run("export-mpc", [*export, "-o", "controller.json"], needs=("search",))
    shaper_from = "controller.json" if st.ok("export-mpc") else "length.json"
    chains = [[{"name": "export-shaper", "argv": ["export-shaper", "--from", shaper_from, "--profile", profile_path, "-o", "shaper.json"],
                "needs": ("export-mpc",) if st.ok("export-mpc") else ("estimate-length",)}]]
    plant = _plant(st)
    if st.ok("export-mpc"):
        loop = ["--controller", "controller.json", "--compare", COMPARE]
    else:
        loop = ["--shaper-from", "length.json", "--compare", COMPARE]
    for name, scenario, out in (("simulate steps", list(STEPS), "closed-loop.parquet"),
                                ("simulate disturbance", ["--scenario", "disturbance"], "disturbance.parquet")):
        if plant is None:
            chains.append([{"name": name, "skip": NO_PLANT}])
            continue
        chains.append([{"name": name, "argv": ["simulate", *_plant_options(plant), *scenario, *loop, "--profile", profile_path,
                                                "-o", out],
                        "needs": ("export-mpc",) if st.ok("export-mpc") else ("estimate-length",),
                        "summary_file": out.replace(".parquet", ".json")}])
    for accel in CURVE_ACCELS:  # the swing-vs-rise curve: the MPC alone on the same steps, PID's flight is the steps stage's
        name, controller = f"accel {accel:g}", f"controller-accel{accel:g}.json"
        chain = [{"name": f"export-mpc {name}", "argv": [*export, "--reference-accel", f"{accel:g}", "-o", controller],
                  "needs": ("export-mpc",)}]
        if plant is None:
            chain.append({"name": f"simulate {name}", "skip": NO_PLANT})
        else:
            flown = f"closed-loop-accel{accel:g}.parquet"
            chain.append({"name": f"simulate {name}", "argv": ["simulate", *_plant_options(plant), *STEPS, "--controller",
                                                                controller, "--profile", profile_path, "-o", flown],
                          "needs": (f"export-mpc {name}",), "after": ("simulate steps",),
                          "summary_file": flown.replace(".parquet", ".json")})
        chains.append(chain)
    from .report_page import assemble_controller, assemble_flight, write_page

    def first_sections():
        t0 = time.perf_counter()
        value = assemble_flight(job, st, profile, table, baseline)
        return value, time.perf_counter() - t0

    if pools[0] is None and workers >= 2 and st.to_run(chains):
        pools[0] = stage_pool(workers)
    (doc, figures), seconds = st.run_chains(chains, pools[0], first_sections)
    notify("page")
    t0 = time.perf_counter()
    assemble_controller(doc, figures, job, st, profile_path, plant)
    write_page(doc, figures)
    st.seconds["page"] = round(seconds + time.perf_counter() - t0, 3)
    return {**doc, "stage_seconds": st.seconds}


#: the closed-loop chains `_after_search` runs at once: export-shaper, the steps, the disturbance, a curve point each
CLOSED_LOOP_CHAINS = 3 + len(CURVE_ACCELS)


def stage_pool(workers: int):
    """Up to `workers` worker processes (no more than there are closed-loop chains) for one flight's
    independent stages; the caller closes it (`_close_stage_pool`)."""
    import multiprocessing as mp

    return mp.get_context("spawn").Pool(min(workers, CLOSED_LOOP_CHAINS), initializer=_stage_worker_init)


def _close_stage_pool(pool, failed: bool, grace_seconds: float = 10.0) -> None:
    """End the stage pool: after the flight's stages (every task returned) the workers leave on
    their own; after an error or an interrupt they are signalled (a stage under way rolls back)
    and, should one not end within `grace_seconds` (the signal taken by one of its library threads
    while its main thread waits for work), killed."""
    import multiprocessing as mp
    import threading

    if not failed:
        pool.close()
        pool.join()
        return
    workers = mp.active_children()
    ending = threading.Thread(target=lambda: (pool.terminate(), pool.join()), daemon=True)
    ending.start()
    ending.join(grace_seconds)
    if ending.is_alive():
        for worker in workers:
            worker.kill()
        ending.join()


def _stage_worker_init() -> None:
    import signal

    import numba

    from ..models import native
    from . import register_all

    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C reaches the whole group: the parent ends the workers
    signal.signal(signal.SIGTERM, _stage_worker_stop)
    register_all()
    numba.set_num_threads(1)
    native.set_threads(1)


def _stage_worker_stop(signum, frame) -> None:
    """The parent's terminate(): a stage under way has its outputs rolled back (no temporary file;
    `run_chain` then ends the worker), an idle worker ends at once; no teardown, no traceback
    (the parent reports the interrupt)."""
    import signal

    from ..store.atomic import in_transaction, interrupt

    signal.signal(signum, signal.SIG_IGN)
    if not in_transaction():
        os._exit(128 + signum)
    interrupt(SystemExit(128 + signum))


def run_chain(folder: str | None, chain: list[dict], records: list[dict], reuse: bool, notify=None):
    """Run `chain`'s stages (`_Stages.run`'s keywords, "after" left to the caller; or {name, skip:
    reason}) in order in
    `folder` (None: here), given the `records` of the stages before: (records, warnings, seconds)."""
    here = os.getcwd()
    if folder is not None:
        os.chdir(folder)
    try:
        st = _Stages(notify or (lambda name: None), reuse)
        st.records = list(records)
        for spec in chain:
            if "skip" in spec:
                st.skip(spec["name"], spec["skip"])
            else:
                st.run(**{k: v for k, v in spec.items() if k != "after"})
        return st.records[len(records):], st.warnings, st.seconds
    except SystemExit as exc:  # only `_stage_worker_stop` raises it, in a worker: the stage's outputs are rolled back
        os._exit(exc.code)
    finally:
        os.chdir(here)


def _plant(st: _Stages) -> dict | None:
    """The simulated plant the white-box estimates describe (cable length, masses), or None."""
    from ..store.estimates import read_length_estimate, read_mass_estimate

    if not (st.ok("estimate-mass") and st.ok("estimate-length")):
        return None
    mass, length = read_mass_estimate("mass.json"), read_length_estimate("length.json")
    values = {"payload_mass_kg": float(mass["payload_mass_kg"]), "cable_length_m": float(length["cable_length_m"]),
              "vehicle_mass_kg": float(mass["vehicle_mass_kg"])}
    if not (values["payload_mass_kg"] > 0.01 and values["cable_length_m"] > 0.05 and all(map(math.isfinite, values.values()))):
        return None
    return values


def _plant_options(plant: dict) -> list[str]:
    """simulate's options for the plant the estimates describe (`_plant`)."""
    return ["--payload", "single", "--length", f"{plant['cable_length_m']:.4f}", "--mass", f"{plant['payload_mass_kg']:.4f}",
            "--vehicle-mass", f"{plant['vehicle_mass_kg']:.4f}"]


def _flight_columns() -> list[str]:
    from ..store.flight import read_flight

    return read_flight("flight.parquet").names


def _prediction_meta() -> dict:
    """predict's summary as its prediction file keeps it (scores, rollout starts [s], horizon)."""
    from ..store.model import read_prediction

    return read_prediction("prediction.parquet")[1]


def _baseline(predicted: dict):
    """The ARX baseline on the model's split, from the prediction's rollout starts."""
    from ..numerics import single_threaded_blas
    from ..report.baseline import arx_baseline
    from ..store.flight import read_flight
    from ..store.model import read_model

    model, flight = read_model("model.json"), read_flight("smooth.parquet")
    horizon_s = predicted["horizon_samples"] * model.ts
    with single_threaded_blas():
        return arx_baseline(model, flight, predicted["starts_s"], horizon_s)
