"""`payloadctl search`: every (delays, rank, training length) scored, a parsimonious pick (sec. 4.6.2-4.6.3)."""

from __future__ import annotations

import time
from pathlib import Path

import typer

from ..errors import DataError, WindowError

from .errors import UsageError, window_error
from .app import app
from .common import (MOST_DELAYS, END_OPTION, JSON_OPTION, START_OPTION, emit, err_console, info, output_option, parse_list,
                     progress, read_table, reads, warn, writes)


def parse_range(text: str, option: str, allow_q: bool = False) -> tuple[list[int] | None, int | None, bool]:
    """'2:60' (inclusive), '2:60:2' (step), '5,10,20' (list); with allow_q the upper end may be 'q'.

    Returns (values or None, low, upper-is-q)."""
    try:
        if ":" in text:
            parts = text.split(":")
            if len(parts) not in (2, 3):
                raise ValueError
            low = int(parts[0])
            if allow_q and parts[1].strip() == "q":
                if len(parts) == 3:
                    raise ValueError
                return None, low, True
            high, step = int(parts[1]), int(parts[2]) if len(parts) == 3 else 1
            if step < 1 or high < low:
                raise ValueError
            values = list(range(low, min(high, MOST_DELAYS + 1) + 1, step))
        else:
            values = sorted({int(v) for v in parse_list(text) or []})
    except ValueError:
        raise UsageError(f"{option} takes LOW:HIGH, LOW:HIGH:STEP or a comma list of integers"
                         f"{' (HIGH may be q)' if allow_q else ''}, got {text!r}") from None
    if not values or values[0] < 1:
        raise UsageError(f"{option} needs values of at least 1, got {text!r}")
    if values[-1] > MOST_DELAYS:
        raise UsageError(f"{option} takes values of at most {MOST_DELAYS} (samples), got {text!r}")
    return values, values[0], False


@app.command("search")
def search_command(
    tables: list[Path] = reads(typer.Argument(..., help="Smoothed flight table(s) (.parquet); several are scored per flight and pooled (mean NMAE).")),
    output: Path = output_option("Search table to write (.parquet, schema payloadctl.search): one row per flight and combination.", parquet=True),
    method: str = typer.Option("dmdc", "--method", help="dmdc (eqs. 4.4-4.10) or havok (eqs. 4.11-4.18); default dmdc, as `report` searches."),
    delays: str = typer.Option(None, "--delays", help="Delay counts q [samples]: LOW:HIGH, LOW:HIGH:STEP or a comma list. Default by the windows rule: 2:60, the 60 scaled on flights under 90 s."),
    rank: str = typer.Option("2:60", "--rank", help="SVD ranks p: LOW:HIGH (HIGH may be q: p <= q, the thesis's range), clipped per q to what the data matrix allows."),
    train_seconds: str = typer.Option(None, "--train-seconds", help="Training lengths [s], comma-separated; longer than the flight holds after the test window is clipped. Default by the windows rule: 30,60,90,120, scaled on flights under 90 s."),
    test_seconds: float = typer.Option(None, "--test-seconds", help="Test window: the first this many seconds [s]. Default by the windows rule: 50 s (thesis) on a flight of 90 s or more, else 5/9 of the flight."),
    rollouts: int = typer.Option(10, "--rollouts", min=1, max=1000, help="Equispaced rollout starts in the test window (thesis: 10)."),
    horizon_seconds: float = typer.Option(None, "--horizon-seconds", help="Length of each rollout [s]. Default by the windows rule: 20 s (thesis), scaled on flights under 90 s; kept in the model file for predict."),
    select: str = typer.Option(None, "--select", help="auto (default with --select-on validation): the ensemble, unless its validation NMAE is more than 10 % above the single best combination's (then that one), either with its input offset and output rows refined (the offset and rows that minimise the rollout error on its own training data, not the mean input and the one-step fit); ensemble: one averaged delay model of the best validated combination per training length and fifth of the delay range, marginally unstable allowed (largest eigenvalue magnitude < 1.003, the average too); best: lowest mean NMAE (default with --select-on test); elbow: the smallest model (eq. 4.23) on the Pareto front within --tolerance of the best (all on the --select-on data)."),
    select_on: str = typer.Option(None, "--select-on", help="validation (default for --protocol honest): pick on rolling-origin folds inside the training span (or --validate-on), never reading the test window; test: the thesis's selection on the test window itself (its reported test NMAE is then optimistic; default for --protocol thesis)."),
    validate_on: Path = reads(typer.Option(None, "--validate-on", help="Cross-flight validation: score every combination's fit on this smoothed table of another flight of the same vehicle (its whole record) instead of the folds.", dir_okay=False)),
    folds: int = typer.Option(2, "--folds", min=1, help="Validation folds inside the training span (rolling origin: each fits beside its validation window)."),
    validation_seconds: float = typer.Option(None, "--validation-seconds", help="Length of each fold's validation window [s] (at least --horizon-seconds). Default by the windows rule: 30 s, scaled on flights under 90 s."),
    validation_rollouts: int = typer.Option(5, "--validation-rollouts", min=1, help="Equispaced rollouts per validation fold."),
    tolerance: float = typer.Option(0.05, "--tolerance", min=0.0, help="Relative NMAE tolerance of --select elbow (0.05 = within 5% of the best)."),
    allow_unstable: bool = typer.Option(False, "--allow-unstable", help="Let models with an eigenvalue magnitude >= 1 be selected."),
    online_offset: bool = typer.Option(True, "--online-offset/--no-online-offset", help="The auto and ensemble picks: before each rollout of their test score (and of predict with their model file), estimate the input disturbance [m/s^2] from the samples before its start (the input offset that fits the 2 s rollouts of the past, at most 30 s, shrunk to a third toward the training offset) and hold it over the rollout; chosen leave one flight out (docs/method.md). The validation folds are scored without it."),
    protocol: str = typer.Option("honest", "--protocol", help="honest: training after the test window; thesis: the thesis code's in-sample protocol."),
    axes: str = typer.Option("n", "--axes", help="Plant preset: n (y = vn, swing_n; u = an_sp) or ne (y = vn, ve, swing_n, swing_e; u = an_sp, ae_sp)."),
    outputs: str = typer.Option(None, "--outputs", help="Comma-separated output columns (default from --axes)."),
    inputs: str = typer.Option(None, "--inputs", help="Comma-separated input columns (default from --axes)."),
    stabilise: bool = typer.Option(True, "--stabilise/--no-stabilise", help="HAVOK: the thesis code's eigenvalue correction of Lambda."),
    stability: str = typer.Option("all", "--stability", help="all: the largest eigenvalue magnitude of every combination (roots of its characteristic polynomial, about a quarter of the compute; with more than two outputs an (ny q)^3 eigenvalue problem each); selected: only of the combinations the selection examines, the others left empty."),
    jobs: int = typer.Option(1, "--jobs", "-j", min=1, max=256, help="Worker processes (1: this process, compiled kernels on all cores; at most one per unit of work is started)."),
    scheduler: str = typer.Option(None, "--scheduler", help="Dask scheduler ADDRESS, or 'local' for a LocalCluster of --jobs workers (pip install 'payloadctl[distributed]')."),
    model: Path = writes(typer.Option(None, "--model", help="Also write the selected model (.json, fitted on the first table); with --select best or elbow byte-identical to fit-dmdc/fit-havok with its settings, the auto and ensemble picks with their refined input offset and output rows. The auto and ensemble picks' file also carries the single best validated model (fit-dmdc's fit of --select best) as its control section: the one export-mpc builds a controller from.", dir_okay=False)),
    plot: Path = writes(typer.Option(None, "--plot", help="Write a PNG: best NMAE against delays and training length, singular values with the chosen rank.", dir_okay=False)),
    start: float = START_OPTION, end: float = END_OPTION,
    as_json: bool = JSON_OPTION,
) -> None:
    """Score every combination of delays q, rank p and training length by mean NMAE over
    equispaced open-loop rollouts in the test window (the metric of `predict`), then select one.

    Windows rule (the defaults of --test-seconds, --horizon-seconds, --validation-seconds,
    --train-seconds, --delays): a flight of T >= 90 s gets the thesis's 50 s test window, 20 s
    rollouts, 30 s validation windows, 30-120 s training and q = 2..60; a shorter one gets each
    of them scaled by T / 90 (a 45 s flight: 25 s test, 10 s rollouts, q = 2..30); under 30 s
    it exits 3 listing values that would fit. Options given override the rule; the model file
    keeps the windows, which predict reuses.

    Scores equal a refit per combination (fit-dmdc/fit-havok then predict) to rounding, from one
    factorisation per training length and compiled rollouts."""
    from ..models import protocol as P
    from ..models.search import METHODS, SELECT_ON, RankRange, Search, SearchSpec, run, warm_up
    from ..models.search.result import SELECTIONS
    from ..store.search import write_search
    from .fit import signal_columns

    if method not in METHODS:
        raise UsageError(f"--method must be one of {', '.join(METHODS)}, got {method!r}")
    if select not in (None, *SELECTIONS):
        raise UsageError(f"--select must be auto, ensemble, best or elbow, got {select!r}")
    if stability not in ("all", "selected"):
        raise UsageError(f"--stability must be all or selected, got {stability!r}")
    P.check_protocol(protocol)
    select_on = select_on or ("test" if protocol == "thesis" else "validation")
    if select_on not in SELECT_ON:
        raise UsageError(f"--select-on must be validation or test, got {select_on!r}")
    if select_on == "validation" and protocol != "honest":
        raise UsageError("--select-on validation needs --protocol honest (the thesis protocol trains over the test window)")
    if validate_on is not None and select_on != "validation":
        raise UsageError("--validate-on needs --select-on validation")
    select = select or ("best" if select_on == "test" else "auto")
    if select in ("auto", "ensemble") and (select_on == "test" or stability != "all"):
        raise UsageError(f"--select {select} needs --select-on validation and --stability all")
    flights = []
    for path in tables:
        flights.append(read_table(path, start, end))
    other = read_table(validate_on) if validate_on is not None else None
    given = {"--test-seconds": test_seconds, "--horizon-seconds": horizon_seconds,
             "--validation-seconds": validation_seconds, "--train-seconds": train_seconds, "--delays": delays}
    shortest = min(range(len(flights)), key=lambda i: len(flights[i]))
    try:
        rule = P.flight_windows(len(flights[shortest]), flights[shortest].ts)
    except WindowError as exc:
        if any(v is None for v in given.values()):
            raise window_error(exc, str(tables[shortest])) from None
        rule = None  # every window given
    if rule is not None:
        test_seconds = rule.test_seconds if test_seconds is None else test_seconds
        horizon_seconds = rule.horizon_seconds if horizon_seconds is None else horizon_seconds
        validation_seconds = rule.validation_seconds if validation_seconds is None else validation_seconds
        train_seconds = ",".join(f"{t:g}" for t in rule.train_seconds) if train_seconds is None else train_seconds
        delays = f"{rule.delays[0]}:{rule.delays[1]}" if delays is None else delays
    if validation_seconds < horizon_seconds:
        raise UsageError(f"--validation-seconds ({validation_seconds:g}) must be at least --horizon-seconds ({horizon_seconds:g})")
    delay_values, _, _ = parse_range(delays, "--delays")
    rank_values, rank_low, up_to_q = parse_range(rank, "--rank", allow_q=True)
    if rank_values is not None and rank_values != list(range(rank_values[0], rank_values[-1] + 1)):
        raise UsageError("--rank takes a contiguous LOW:HIGH range")
    try:
        lengths = [float(t) for t in parse_list(train_seconds) or []]
    except ValueError:
        raise UsageError(f"--train-seconds takes comma-separated seconds, got {train_seconds!r}") from None
    if not lengths or not all(0 < t < float("inf") for t in lengths):
        raise UsageError("--train-seconds needs positive, finite lengths")
    outs, ins = signal_columns(axes, outputs, inputs)
    spec = SearchSpec(method, tuple(delay_values), RankRange(rank_low, None if up_to_q else rank_values[-1]),
                      tuple(lengths), tuple(outs), tuple(ins), protocol, test_seconds, rollouts, horizon_seconds,
                      stabilise, eigenvalues=stability == "all", select_on=select_on, folds=folds,
                      validation_seconds=validation_seconds, validation_rollouts=validation_rollouts)
    windows = {"test_seconds": test_seconds, "horizon_seconds": horizon_seconds, "validation_seconds": validation_seconds,
               "train_seconds": list(spec.train_seconds), "delays": [min(delay_values), max(delay_values)],
               "given": sorted(k for k, v in given.items() if v is not None),
               "rule": None if rule is None else rule.to_dict()}
    if rule is not None:
        info(f"windows: test {test_seconds:g} s, horizon {horizon_seconds:g} s, validation {validation_seconds:g} s, "
             f"training {train_seconds} s, delays {delays}; rule: {rule.reason}"
             + (f"; given: {', '.join(windows['given'])}" if windows["given"] else ""))
    names = [p.stem for p in tables]
    if len(set(names)) != len(names) or (len(names) > 1 and "pooled" in names):  # "pooled": the mean row
        names = [str(p) for p in tables]

    compile_seconds = warm_up(method, info)
    bar = progress(disable=as_json and not err_console.is_terminal)
    state = {"done": 0, "t0": time.perf_counter()}
    with bar:
        task = bar.add_task(f"search {method}", total=None, rate="")

        def on_start(total):
            bar.update(task, total=total)

        def on_done(n):
            state["done"] += n
            rate = state["done"] / max(time.perf_counter() - state["t0"], 1e-9)
            bar.update(task, completed=state["done"], rate=f"{rate:,.0f}/s")

        t0 = time.perf_counter()
        state["t0"] = t0
        try:
            result = run(flights, names, spec, jobs, scheduler, on_start, on_done, other)
        except DataError as exc:
            raise window_error(exc, str(tables[0])) from None
        seconds = time.perf_counter() - t0
    for note in result.notes:
        info(note)

    found = Search(result, flights, other)
    try:
        pick = found.select(select, tolerance, allow_unstable, online_offset)
    except DataError as exc:
        raise window_error(exc, str(tables[0])) from None
    per_flight, sel_row = pick.per_flight, pick.summary
    chosen, fitted = (pick.rows[0] if pick.rows else None), pick.model
    select, auto = pick.how, pick.auto
    selection = {"select": select, "auto": auto, "select_on": select_on, "validate_on": None if validate_on is None else validate_on.stem,
                 "folds": folds if select_on == "validation" and validate_on is None else 0,
                 "validation_seconds": validation_seconds, "validation_rollouts": validation_rollouts,
                 "tolerance": tolerance, "allow_unstable": allow_unstable,
                 "scope": result.scope, "selected": sel_row, "per_flight": per_flight, "windows": windows}
    if chosen is None and (model is not None or plot is not None):
        raise DataError("no stable model in the grid to write or plot (--allow-unstable selects anyway)", str(tables[0]))
    sources = [{"name": n, "sha256": f.meta.get("sha256")} for n, f in zip(names, flights)]
    write_search(output, result, selection, sources)

    if fitted is None and (model is not None or plot is not None):
        fitted = _fit_selected(result, chosen, flights[0], tables[0])
    control = None
    if model is not None:
        from ..models.prediction import with_scoring
        from ..store.model import write_model

        control_fit = None
        if pick.model is not None:  # averaged or refined: export-mpc builds on the single best validated fit
            best = found.select("best", tolerance, allow_unstable)
            if best.rows:
                control = best.summary
                control_fit = _fit_selected(result, best.rows[0], flights[0], tables[0])
        write_model(model, with_scoring(fitted, horizon_seconds, rollouts, windows["rule"]), control_fit)
        warnings = (control_fit or fitted).warnings  # of the model export-mpc builds on
        for text in warnings:
            warn(f"{model}: {text} (predict scores it; export-mpc refuses it)")
    if plot is not None:
        from ..plotting.search import search_png
        from ..store.atomic import write_bytes

        singular = fitted.singular_values if len(fitted.singular_values) else _fit_selected(result, chosen, flights[0], tables[0]).singular_values
        write_bytes(plot, search_png(result, chosen, singular, allow_unstable))

    sel = sel_row
    summary = {"output": str(output), "method": method, "selected": sel, "select": select, "auto": auto,
               "select_on": select_on, "windows": windows,
               "best": per_flight[result.scope]["best"], "elbow": per_flight[result.scope]["elbow"],
               "per_flight": per_flight, "combinations": int(len(result.rows(result.scope))),
               "rows": int(len(result.columns["delays"])), "seconds": round(seconds, 6),
               "compile_seconds": round(compile_seconds, 6), "notes": result.notes,
               "warnings": warnings if model is not None else [],
               **({"model": str(model), "control_model": control or sel} if model is not None else {}),
               **({"plot": str(plot)} if plot is not None else {})}
    head = f"{method}: {summary['combinations']} combinations in {seconds:.3f} s (+{compile_seconds:.2f} s kernel load)"
    if sel is None:
        human = f"{head}; no stable model in the grid (--allow-unstable selects anyway) -> {output}"
    else:
        where = "on the test window (thesis selection: optimistic)" if select_on == "test" else (
            f"on {validate_on.stem}" if validate_on is not None else f"on {folds} validation folds")
        val = "" if select_on == "test" else (
            f"validation NMAE {sel['validation_nmae']:.4f} +/- {sel['validation_spread']:.4f}, ")
        what = (f"{len(sel['ensemble'])} models averaged, q <= {sel['delays']}" if select == "ensemble" else
                f"q = {sel['delays']}, p = {sel['rank']}, {sel['train_seconds']:g} s training")
        if auto or select == "ensemble":
            what += ", input offset and rows refined"
        human = (f"{head}; {select} {where}: {what}, "
                 f"{val}test NMAE {sel['test_nmae']:.4f} +/- {sel['test_spread']:.4f} (spread over rollouts"
                 f"{'' if select_on == 'test' else ' and folds'}) -> {output}")
        versus = sel.get("auto_comparison")
        if versus is not None and not versus["told_apart"]:
            human += (f"\nvalidation cannot tell the ensemble ({versus['ensemble_validation_nmae']:.4f} +/- "
                      f"{versus['ensemble_validation_spread']:.4f}) from the single best ({versus['best_validation_nmae']:.4f}"
                      f" +/- {versus['best_validation_spread']:.4f}): the difference is within the spread over folds")
        if control is not None:
            human += (f"\n{model} also carries the single best {'validated ' if select_on == 'validation' else ''}model "
                      f"(q = {control['delays']}, p = {control['rank']}, {control['train_seconds']:g} s training) as the "
                      "one export-mpc builds a controller from")
    emit(summary, as_json, human)


def _fit_selected(result, i, flight, path):
    """The selected model, fitted exactly as fit-dmdc/fit-havok do; errors name the table."""
    from ..models.search.result import fit_row

    try:
        return fit_row(result, i, flight)
    except DataError as exc:
        raise DataError(exc.message, str(path)) from None
