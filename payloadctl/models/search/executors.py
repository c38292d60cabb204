"""Where the units of work run: in this process, in local worker processes, or on a Dask
cluster (the scores do not depend on where); `run` plans, executes and assembles a search, and
`search` is its front door for flight tables."""

from __future__ import annotations

from functools import partial

from ...errors import DataError, SettingError
from ...numerics import single_threaded_blas
from ...table import Flight
from .. import native
from .. import protocol as P
from ..fitting import AXES
from ..methods import METHODS, method_of
from .factors import _ranks_for
from .grid import SELECT_ON, RankRange, SearchSpec, Unit, _split, plan
from .result import Search, SearchResult, assemble
from .scoring import Scores, run_unit, warm_up

def _unit_task(spec: SearchSpec, unit: Unit, threads: int) -> Scores:
    """A unit run by a worker process (local pool or Dask): its kernels on `threads` threads."""
    return run_unit(spec, unit, threads)


def _unit_cost(unit: Unit) -> float:
    """A unit's relative cost: its rollout steps per combination times its delay counts' widths."""
    window = unit.window
    return window.samples * len(next(iter(window.starts.values()))) * sum(unit.delays)


def _worker_init(method: str) -> None:
    import signal

    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C reaches the whole group: the parent ends the workers
    warm_up(method)


def execute(spec: SearchSpec, units: list[Unit], jobs: int = 1, scheduler: str | None = None,
            on_done=None) -> list[Scores]:
    """Run the units: in this process (jobs 1: on native.threads() threads, a unit each, its kernel on
    one), in `jobs` local worker processes, or on a Dask cluster (`scheduler` an address, or "local"
    for a LocalCluster of `jobs` workers). `on_done(k, scores)` is called as each unit finishes. The
    scores do not depend on where a unit ran."""
    results: list[Scores | None] = [None] * len(units)

    def finished(k, sc):
        results[k] = sc
        if on_done is not None:
            on_done(k, sc)

    if scheduler is not None:
        try:
            from dask.distributed import Client, LocalCluster, as_completed
        except ImportError:  # pragma: no cover - depends on the install
            raise DataError("a Dask scheduler needs dask.distributed: pip install 'payloadctl[distributed]'") from None
        cluster = None
        if scheduler == "local":
            cluster = LocalCluster(n_workers=max(1, jobs), threads_per_worker=1, processes=True,
                                   dashboard_address=None, silence_logs=40)
            client = Client(cluster)
        else:
            try:
                client = Client(scheduler, timeout=10)
            except (OSError, TimeoutError) as exc:
                raise DataError(f"cannot reach this Dask scheduler: {exc}", scheduler) from None
        try:
            futures = [client.submit(_unit_task, spec, unit, 1, pure=False) for unit in units]
            index = {f.key: k for k, f in enumerate(futures)}
            for future in as_completed(futures):
                finished(index[future.key], future.result())
        finally:
            client.close()
            if cluster is not None:
                cluster.close()
        return results
    import concurrent.futures as cf

    if jobs <= 1:
        # the costliest units first, so that the threads end together; each unit's kernels get its
        # share of the threads (native.parallel_map)
        order = sorted(range(len(units)), key=lambda k: -_unit_cost(units[k]))
        with single_threaded_blas():
            native.parallel_map([partial(run_unit, spec, units[k]) for k in order],
                                lambda i, sc: finished(order[i], sc))
        return results
    import multiprocessing as mp

    with cf.ProcessPoolExecutor(max_workers=min(jobs, len(units)), mp_context=mp.get_context("spawn"), initializer=_worker_init,
                                initargs=(spec.method,)) as pool:
        futures = {pool.submit(_unit_task, spec, unit, 1): k for k, unit in enumerate(units)}
        for future in cf.as_completed(futures):
            finished(futures[future], future.result())
    return results


def run(flights, names: list[str], spec: SearchSpec, jobs: int = 1, scheduler: str | None = None,
           on_start=None, on_done=None, validate_on=None) -> SearchResult:
    """Score every combination of the grid on every flight (Flight objects; `names` label them), on the
    test window and (spec.select_on "validation") on validation data: folds inside each flight's
    training span, or the flight `validate_on` (cross-flight validation).

    `on_start(total_combinations)` and `on_done(combinations)` report progress."""
    if spec.method not in METHODS:
        raise DataError(f"unknown method {spec.method!r} (choose from {', '.join(METHODS)})")
    groups = 1 if (jobs <= 1 and scheduler is None) else 4
    warm_up(spec.method)  # announces a first-run compile
    units, lengths, notes = plan(flights, spec, groups, validate_on)
    if on_start is not None:
        ny, nu = len(spec.outputs), len(spec.inputs)
        total = sum(len(_ranks_for(q, spec.ranks, ny, nu, len(u.window.y_train), method_of(spec.method), 10**9)) for u in units
                    for q in u.delays)
        on_start(total)
    with single_threaded_blas():
        scores = execute(spec, units, jobs, scheduler, None if on_done is None else (lambda k, sc: on_done(len(sc.delays))))
        result = assemble(spec, names, flights[0].ts, lengths, units, scores, notes)
    result.windows = [_split(f, spec, max(lengths)).to_dict(f.ts) for f in flights]
    return result


def search(flights, method: str = "dmdc", delays=range(2, 61), ranks=(2, 60), train_seconds=(30, 60, 90, 120), *,
           axes: str = "n", outputs=None, inputs=None, protocol: str = "honest", test_seconds: float = P.TEST_SECONDS,
           rollouts: int = P.ROLLOUTS, horizon_seconds: float = P.HORIZON_SECONDS, stabilise: bool = True,
           select_on: str | None = None, validate_on: Flight | None = None, folds: int = 2,
           validation_seconds: float = 30.0, validation_rollouts: int = 5, every_radius: bool = True,
           jobs: int = 1, scheduler: str | None = None, names=None, on_start=None, on_done=None) -> Search:
    """Score every (delays, rank, training length) on one or several flights (thesis sec. 4.6.2).

    Parameters
    ----------
    flights : Flight or list of Flight
        Smoothed flight tables of one sample time.
    method : str
        "dmdc" or "havok".
    delays : iterable of int
        Delay counts q [samples].
    ranks : tuple (low, high)
        SVD ranks p; high None means up to q (the thesis's p <= q).
    train_seconds : iterable of float
        Training lengths [s], clipped to what the flights hold after the test window.
    axes, outputs, inputs : optional
        The plant: preset "n" or "ne", or explicit column names.
    protocol, test_seconds, rollouts, horizon_seconds : optional
        The scoring protocol (honest: training after the test window).
    stabilise : bool
        HAVOK: the thesis code's eigenvalue correction of Lambda.
    select_on : str, optional
        "validation" (default with the honest protocol) or "test".
    validate_on : Flight, optional
        Another flight to validate on instead of folds inside the training span.
    folds, validation_seconds, validation_rollouts : optional
        The validation folds.
    every_radius : bool
        Compute every combination's spectral radius (else only those a selection examines).
    jobs, scheduler : optional
        Worker processes, or a Dask scheduler address.
    names : list of str, optional
        Labels of the flights in the table (default flight0, flight1, ...).
    on_start, on_done : callable, optional
        Progress callbacks (total combinations; combinations done).

    Returns
    -------
    Search
        The scores, ready to select and refit.
    """
    flights = [flights] if isinstance(flights, Flight) else list(flights)
    if method not in METHODS:
        raise SettingError(f"the method must be one of {', '.join(METHODS)}, got {method!r}")
    P.check_protocol(protocol)
    select_on = select_on or ("test" if protocol == "thesis" else "validation")
    if select_on not in SELECT_ON or (select_on == "validation" and protocol != "honest"):
        raise SettingError(f"selection on {select_on!r} needs the honest protocol and is validation or test")
    if axes not in AXES:
        raise SettingError(f"axes must be one of {', '.join(AXES)}, got {axes!r}")
    low, high = ranks
    spec = SearchSpec(method, tuple(int(q) for q in delays), RankRange(int(low), None if high in (None, "q") else int(high)),
                      tuple(float(t) for t in train_seconds), tuple(outputs or AXES[axes][0]),
                      tuple(inputs or AXES[axes][1]), protocol, test_seconds, rollouts, horizon_seconds, stabilise,
                      eigenvalues=every_radius, select_on=select_on, folds=folds,
                      validation_seconds=validation_seconds, validation_rollouts=validation_rollouts)
    names = list(names or [f"flight{i}" for i in range(len(flights))])
    result = run(flights, names, spec, jobs, scheduler, on_start, on_done, validate_on)
    return Search(result, flights, validate_on)

