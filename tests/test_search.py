"""payloadctl search: scores equal a refit, elbow selection, recovery of a known system, the CLI."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from payloadctl.models.fitting import identify
from payloadctl.models.prediction import score
from payloadctl.models.search import RankRange, Search, SearchResult, SearchSpec, model_dimension, run, select
from payloadctl.store.flight import write_flight
from payloadctl.store.search import read_search
from payloadctl.table import Flight, new_meta

sys.path.insert(0, str(Path(__file__).parent))
from conftest import run_cli  # noqa: E402

TS = 0.03


def delay_system_flight(seconds: float, seed: int, noise: float = 0.002) -> Flight:
    """A known stable linear delay system (a damped swing driven by a velocity loop) as a flight table:
    v_{k+1} = 0.98 v_k + 0.03 a_k - 0.05 th_{k-2};  th_{k+1} = 1.96 th_k - 0.97 th_{k-1} + 0.004 (v_k - v_{k-1}) / TS
    with piecewise-constant random acceleration steps, plus measurement noise."""
    rng = np.random.default_rng(seed)
    n = int(round(seconds / TS))
    a = np.repeat(rng.uniform(-1.5, 1.5, n // 300 + 1), 300)[:n] + 0.2
    v, th = np.zeros(n), np.zeros(n)
    for k in range(3, n - 1):
        v[k + 1] = 0.98 * v[k] + 0.03 * a[k] - 0.05 * th[k - 2]
        th[k + 1] = 1.96 * th[k] - 0.97 * th[k - 1] + 0.004 * (v[k] - v[k - 1]) / TS
    data = {"time": np.arange(n) * TS, "vn": v + noise * rng.standard_normal(n),
            "swing_n": th + 0.1 * noise * rng.standard_normal(n), "an_sp": a}
    return Flight(pd.DataFrame(data), new_meta(TS, {"name": f"delay-system-{seed}", "sha256": None, "format": "test"}))


def spec(method, delays=range(2, 7), ranks=RankRange(2, 13), train=(30.0, 45.0), protocol="honest", select_on=None,
         **kw):
    return SearchSpec(method, tuple(delays), ranks, train, ("vn", "swing_n"), ("an_sp",), protocol=protocol,
                      select_on=select_on or ("test" if protocol == "thesis" else "validation"), **kw)


@pytest.mark.parametrize("method", ["dmdc", "havok"])
@pytest.mark.parametrize("protocol", ["honest", "thesis"])
def test_scores_equal_a_refit(method, protocol):
    flight = delay_system_flight(100.0, seed=1)
    result = run([flight], ["f"], spec(method, protocol=protocol))
    c = result.columns
    assert len(c["delays"]) == sum(len(range(2, min(13, 2 * q + 1) + 1)) for q in range(2, 7)) * 2
    for i in range(len(c["delays"])):
        model = identify(flight, method, int(c["delays"][i]), int(c["rank"][i]), protocol=protocol,
                         train_samples=int(c["train_samples"][i]))
        ref = score(model, flight)
        np.testing.assert_allclose([c["nmae_vn"][i], c["nmae_swing_n"][i]], ref.nmae, rtol=1e-9)
        np.testing.assert_allclose(c["max_eigenvalue_magnitude"][i], model.eigenvalue_magnitudes[0], rtol=1e-9)
        assert c["model_dimension"][i] == (2 * c["delays"][i]) ** 2 + 2 * c["delays"][i]


def test_without_the_compiled_kernels_the_numpy_references_give_the_same_search_and_pick(monkeypatch):
    """No C compiler (models.native.load() None): every kernel's numpy reference runs instead, and the
    table and the default (refined) pick equal the compiled ones to rounding."""
    from payloadctl.models import native

    flight = delay_system_flight(100.0, seed=2)
    grid = spec("dmdc", delays=range(2, 5), ranks=RankRange(2, 6), train=(30.0,))
    results = []
    for compiled in (True, False):
        if not compiled:
            monkeypatch.setitem(native._state, "lib", None)
        assert (native.load() is not None) == compiled
        result = run([flight], ["f"], grid)
        results.append((result.columns, Search(result, [flight]).select("auto").summary))
    (compiled_cols, compiled_pick), (numpy_cols, numpy_pick) = results
    for key in ("nmae_vn", "nmae_swing_n", "validation_nmae", "max_eigenvalue_magnitude"):
        np.testing.assert_allclose(numpy_cols[key], compiled_cols[key], rtol=1e-9)
    assert numpy_pick["delays"] == compiled_pick["delays"] and numpy_pick["rank"] == compiled_pick["rank"]
    assert numpy_pick["validation_nmae"] == pytest.approx(compiled_pick["validation_nmae"], rel=1e-9)
    assert numpy_pick["test_nmae"] == pytest.approx(compiled_pick["test_nmae"], rel=1e-9)


@pytest.mark.parametrize("ny", [1, 2, 3])
def test_kernel_spectral_radius_equals_lapacks(ny):
    """The kernels' spectral radius (characteristic polynomial + Aberth iteration, warm-started from
    the previous model's roots; three outputs go to LAPACK) equals numpy's eigenvalues of the block
    companion matrix, for delay models with roots inside, near and outside the unit circle."""
    from payloadctl.models.search import kernels
    from payloadctl.linear import from_output_rows, spectral_radius

    rng = np.random.default_rng(ny)
    for q in (2, 7, 20):
        n = ny * q
        roots, warm = np.zeros((2, n)), False  # cold first, then from the previous model's roots
        for scale in (0.3, 0.9, 1.0, 1.1, 2.0):
            G = rng.standard_normal((ny, 1 + n)) * scale / np.sqrt(n)
            radius = kernels.polynomial_radius(G, q, 1, roots, warm)
            warm = not np.isnan(radius)
            assert warm == (ny <= 2)
            if ny > 2:
                radius = kernels.companion_radius(G, q, 1)
            assert radius == pytest.approx(spectral_radius(from_output_rows(G, 1)[0]), rel=1e-9)


@pytest.mark.parametrize("ny", [1, 2, 3])
@pytest.mark.parametrize("rollouts", [1, 3, 7, 10, 12])
def test_kernel_rollouts_equal_a_plain_loop(ny, rollouts):
    """The kernel's lockstep passes (five, then two rollouts; outputs in pairs) against a plain
    per-rollout, per-step simulation of y_{k+1} = G [u_k, y_k, ..., y_{k-q+1}] and its weighted MAE."""
    from payloadctl.models.search import kernels

    rng = np.random.default_rng(ny * 100 + rollouts)
    q, nu, samples = 4, 2, 60
    G = 0.15 * rng.standard_normal((ny, nu + ny * q))
    y, u = rng.standard_normal((200, ny)), rng.standard_normal((200, nu))
    starts = np.sort(rng.choice(np.arange(q, 200 - samples), rollouts, replace=False)).astype(np.int64)
    weights = rng.uniform(0.5, 2.0, ny)
    err, _ = kernels.rollout_score(G, q, y, u, starts, samples, weights)
    total = np.zeros(ny)
    for s in starts:
        window = [y[s - j] for j in range(q)]  # newest first
        for k in range(s, s + samples - 1):
            nxt = G @ np.concatenate([u[k], *window])
            total += np.abs(nxt - y[k + 1])
            window = [nxt] + window[:-1]
    np.testing.assert_allclose(err, total * weights / (rollouts * samples), rtol=1e-12)


def test_a_diverging_rollout_scores_infinite_not_a_finite_number():
    """Kernel scores of a model whose rollouts overflow stay non-finite (no fast-math assumptions
    about inf and NaN), so that selection skips them."""
    from payloadctl.models.search import kernels

    q, samples = 3, 2000
    G = np.zeros((2, 1 + 2 * q))
    G[:, 1:3] = 3.0 * np.eye(2)  # y_{k+1} = 3 y_k: overflows within 700 steps
    y, u = np.ones((samples + 20, 2)), np.zeros((samples + 20, 1))
    starts = np.array([5, 7, 9, 11, 13], dtype=np.int64)
    err, _ = kernels.rollout_score(G, q, y, u, starts, samples, np.ones(2))
    assert not np.any(np.isfinite(err))


def _table(errors: dict, unstable=()) -> SearchResult:
    """A hand-made result: {(delays, rank): nmae_mean} on one 30 s training length."""
    keys = sorted(errors)
    q = np.array([k[0] for k in keys])
    radius = np.array([1.2 if k in unstable else 0.9 for k in keys])
    cols = {"flight": np.array(["f"] * len(keys), dtype=object), "delays": q, "rank": np.array([k[1] for k in keys]),
            "train_samples": np.full(len(keys), 1000), "train_seconds": np.full(len(keys), 30.0),
            "nmae_mean": np.array([errors[k] for k in keys]), "validation_nmae": np.array([errors[k] for k in keys]),
            "stable": radius < 1,
            "max_eigenvalue_magnitude": radius, "model_dimension": np.array([model_dimension(int(v), 2, 1) for v in q])}
    return SearchResult(spec("dmdc"), ["f"], TS, [1000], cols)


def test_elbow_takes_the_smallest_model_within_tolerance_and_never_an_unstable_one():
    # a flat curve past q = 6: the best is at q = 20, but q = 6 is within 5 %
    errors = {(q, 4): 0.2 / q if q < 6 else 0.0330 - 0.0001 * (q - 6) / 14 for q in range(2, 21)}
    flat = _table(errors)
    best, elbow = select(flat, "best"), select(flat, "elbow", 0.05)
    assert flat.columns["delays"][best] == 20 and flat.columns["delays"][elbow] == 6
    assert select(flat, "elbow", 0.0) == best
    # a steep curve: elbow = best
    steep = _table({(q, 4): 1.0 / q for q in range(2, 21)})
    assert select(steep, "elbow") == select(steep, "best")
    # the unstable best is skipped unless allowed
    shaky = _table({(3, 2): 0.01, (8, 2): 0.05}, unstable={(3, 2)})
    assert shaky.columns["delays"][select(shaky, "best")] == 8
    assert shaky.columns["delays"][select(shaky, "elbow")] == 8
    assert shaky.columns["delays"][select(shaky, "best", allow_unstable=True)] == 3


def test_search_recovers_a_model_as_good_as_the_grids_best_on_held_out_data():
    train_flight, held_out = delay_system_flight(150.0, seed=2), delay_system_flight(100.0, seed=3)
    result = run([train_flight], ["f"], spec("dmdc", delays=range(1, 6), ranks=RankRange(1, 11), train=(45.0,)))
    c = result.columns
    held = []
    for i in range(len(c["delays"])):
        model = identify(train_flight, "dmdc", int(c["delays"][i]), int(c["rank"][i]), train_samples=int(c["train_samples"][i]))
        held.append(score(model, held_out).nmae_mean)
    chosen = select(result, "best")
    assert held[chosen] <= 1.10 * min(held)
    assert held[chosen] < 0.1  # 20 s open-loop rollouts of the true system (q = 3) with noisy starts
    assert c["delays"][chosen] >= 3


def test_cli_model_bytes_jobs_dask_and_clipping(tmp_path):
    table = tmp_path / "flight.parquet"
    write_flight(table, delay_system_flight(100.0, seed=4))
    args = ["search", table, "--method", "dmdc", "--delays", "2:5", "--rank", "2:q", "--train-seconds", "30,60"]
    one = run_cli(*args, "-o", tmp_path / "one.parquet", "--model", tmp_path / "best.json",
                  "--plot", tmp_path / "search.png", "--select", "elbow", "--json")
    summary = one.json()
    assert "clipped to 49.98 s" in one.stderr  # 100 s - 50 s test window
    sel = summary["selected"]
    assert set(sel) >= {"delays", "rank", "train_seconds", "nmae_mean"} and summary["combinations"] == 10 * 2  # p = 2..q for q = 2..5, two lengths
    assert summary["seconds"] > 0 and "compile_seconds" in summary
    run_cli("fit-dmdc", table, "--delays", sel["delays"], "--rank", sel["rank"], "--train-samples", sel["train_samples"],
            "-o", tmp_path / "fit.json")
    assert (tmp_path / "fit.json").read_bytes() == (tmp_path / "best.json").read_bytes()
    assert (tmp_path / "search.png").read_bytes()[:4] == b"\x89PNG"
    rows, meta = read_search(tmp_path / "one.parquet")
    assert len(rows) == 20 and meta["selection"]["selected"]["delays"] == sel["delays"]
    assert list(rows.columns[-7:]) == ["nmae_mean", "nmae_spread", "validation_nmae", "validation_spread",
                                       "model_dimension", "stable", "max_eigenvalue_magnitude"]
    assert summary["select_on"] == "validation" and sel["validation_nmae"] > 0 and sel["test_spread"] > 0
    assert sel["test_nmae"] == sel["nmae_mean"] == pytest.approx(
        rows["nmae_mean"][(rows["delays"] == sel["delays"]) & (rows["rank"] == sel["rank"])
                          & (rows["train_samples"] == sel["train_samples"])].item(), rel=1e-15)
    # --method left out: dmdc, the default (the same bytes)
    run_cli(*args[:2], *args[4:], "--select", "elbow", "-o", tmp_path / "two.parquet", "--jobs", "2")
    run_cli(*args, "--select", "elbow", "-o", tmp_path / "dask.parquet", "--scheduler", "local", "--jobs", "2")
    reference = (tmp_path / "one.parquet").read_bytes()
    assert (tmp_path / "two.parquet").read_bytes() == reference
    assert (tmp_path / "dask.parquet").read_bytes() == reference
    bad = run_cli("search", tmp_path / "missing.parquet", "--method", "dmdc", "-o", tmp_path / "x.parquet", check=3)
    assert "missing.parquet" in bad.stderr and not (tmp_path / "x.parquet").exists()


def test_several_flights_are_scored_each_and_pooled():
    flights = [delay_system_flight(100.0, seed=5), delay_system_flight(100.0, seed=6)]
    result = run(flights, ["a", "b"], spec("dmdc", delays=range(2, 4), ranks=RankRange(2, 4), train=(30.0,)))
    c = result.columns
    a, b, pooled = result.rows("a"), result.rows("b"), result.rows("pooled")
    assert len(a) == len(b) == len(pooled) == 6
    np.testing.assert_allclose(c["nmae_mean"][pooled], (c["nmae_mean"][a] + c["nmae_mean"][b]) / 2, rtol=1e-12)
    assert select(result, "best") in set(pooled)


@pytest.mark.real
def test_scores_equal_a_refit_on_a_real_flight(tmp_path):
    from conftest import real_flight
    from payloadctl.store.flight import read_flight

    folder = real_flight("l1.0-mp0.2-w0.5")
    run_cli("ingest", folder / "processed.csv", "--format", "thesis-csv", "-o", tmp_path / "raw.parquet")
    run_cli("smooth", tmp_path / "raw.parquet", "-o", tmp_path / "flight.parquet")
    flight = read_flight(tmp_path / "flight.parquet")
    for method in ("dmdc", "havok"):
        result = run([flight], ["f"], spec(method, delays=(2, 5, 9), ranks=RankRange(2, 19), train=(30.0, 60.0)))
        c = result.columns
        for i in range(0, len(c["delays"]), 2):
            model = identify(flight, method, int(c["delays"][i]), int(c["rank"][i]), train_samples=int(c["train_samples"][i]))
            np.testing.assert_allclose([c["nmae_vn"][i], c["nmae_swing_n"][i]], score(model, flight).nmae, rtol=1e-9)
            np.testing.assert_allclose(c["max_eigenvalue_magnitude"][i], model.eigenvalue_magnitudes[0], rtol=1e-7)


def test_lazy_stability_selects_what_the_full_table_selects():
    from dataclasses import replace

    from payloadctl.models.search import lazy_radius

    flight = delay_system_flight(100.0, seed=7)
    full = run([flight], ["f"], spec("havok", delays=range(2, 6), ranks=RankRange(2, 9), train=(30.0,)))
    lazy = run([flight], ["f"], replace(spec("havok", delays=range(2, 6), ranks=RankRange(2, 9), train=(30.0,)),
                                           eigenvalues=False))
    assert np.all(np.isnan(lazy.columns["max_eigenvalue_magnitude"]))
    evaluate = lazy_radius(lazy, [flight])
    for how in ("best", "elbow"):
        row = select(lazy, how, evaluate=evaluate)
        assert row == select(full, how)
        np.testing.assert_allclose(lazy.columns["max_eigenvalue_magnitude"][row],
                                   full.columns["max_eigenvalue_magnitude"][row], rtol=1e-9)


def _with_test_window_changed(flight: Flight, seconds: float = 50.0) -> Flight:
    """The same flight with its outputs and input inside the first `seconds` (the test window) replaced."""
    data = flight.data.copy()
    n = int(np.ceil(seconds / TS - 1e-9))
    rng = np.random.default_rng(99)
    for c in ("vn", "swing_n", "an_sp"):
        data.loc[: n - 1, c] = data[c].to_numpy()[:n][::-1] * 1.7 + 0.05 * rng.standard_normal(n)
    return Flight(data, flight.meta)


def test_the_default_pick_never_reads_the_test_window():
    """Changing only the test window's data changes the test scores but neither the validation scores
    nor the picks (best, elbow, ensemble members)."""
    from payloadctl.models.search import ensemble

    flight = delay_system_flight(160.0, seed=11)
    other = _with_test_window_changed(flight)
    grid = spec("dmdc", delays=range(2, 9), ranks=RankRange(2, 13), train=(30.0, 60.0, 90.0))
    a, b = run([flight], ["f"], grid), run([other], ["f"], grid)
    assert not np.allclose(a.columns["nmae_mean"], b.columns["nmae_mean"])
    np.testing.assert_array_equal(a.columns["validation_nmae"], b.columns["validation_nmae"])
    for how in ("best", "elbow"):
        i, j = select(a, how), select(b, how)
        assert (a.columns["delays"][i], a.columns["rank"][i], a.columns["train_seconds"][i]) == \
            (b.columns["delays"][j], b.columns["rank"][j], b.columns["train_seconds"][j])
    ea, eb = ensemble(a, [flight]), ensemble(b, [other])
    assert ea.rows == eb.rows and ea.validation_nmae == eb.validation_nmae and ea.test_nmae != eb.test_nmae
    np.testing.assert_array_equal(ea.model.A, eb.model.A)
    # the thesis's selection on the test window does move
    moved = [select(a, "best", on="test", allow_unstable=True), select(b, "best", on="test", allow_unstable=True)]
    assert a.columns["nmae_mean"][moved[0]] != b.columns["nmae_mean"][moved[1]]


def test_the_honest_pick_is_within_ten_percent_of_the_grids_best_test_score_on_a_known_system():
    from payloadctl.models.search import ensemble

    flight = delay_system_flight(160.0, seed=12)
    result = run([flight], ["f"], spec("dmdc", delays=range(1, 9), ranks=RankRange(1, 13), train=(30.0, 60.0, 90.0)))
    c = result.columns
    oracle = c["nmae_mean"][select(result, "best", on="test")]
    pick = ensemble(result, [flight])
    assert pick.test_nmae <= 1.10 * oracle
    assert c["nmae_mean"][select(result, "best")] <= 1.10 * oracle
    assert 0 < pick.test_spread < pick.test_nmae and 0 < pick.validation_spread


def test_the_default_rule_compares_the_candidates_on_validation_on_long_and_short_records():
    """auto_pick on a flight whose training span lets both folds fit every training length whole and
    on a shorter one, where the folds clip the 90 s length: the single best on validation is within
    10 % of the grid's best test score; Search.select() takes auto_pick's choice, refined, on both."""
    from payloadctl.models.search import folds_cover_lengths
    from payloadctl.models.search.select import auto_pick

    grid = spec("dmdc", delays=range(1, 9), ranks=RankRange(1, 13), train=(30.0, 60.0, 90.0))
    long = delay_system_flight(220.0, seed=12)
    result = run([long], ["f"], grid)
    assert folds_cover_lengths([long], grid, result.lengths)
    c = result.columns
    assert c["nmae_mean"][select(result, "best")] <= 1.10 * c["nmae_mean"][select(result, "best", on="test")]
    short = delay_system_flight(160.0, seed=12)
    clipped = run([short], ["f"], grid)
    assert not folds_cover_lengths([short], grid, clipped.lengths)
    found = Search(result, [long])  # the Python API's default pick is the CLI's: auto
    pick = found.select()
    how, chosen, versus = auto_pick(result, [long], select(result, "best"))
    assert pick.how == how and pick.auto and pick.rows == chosen.rows and versus is not None
    assert pick.model.options["input_offset"]["refined"] and pick.model.delays == c["delays"][pick.rows[0]]
    assert pick.model.options["rows_refinement"]["radius_limit"] == 1.003
    assert np.max(pick.model.eigenvalue_magnitudes) < 1.003
    np.testing.assert_array_equal(found.fit_selected().u_bar_, pick.model.u_bar)
    hedge = Search(clipped, [short]).select()
    assert hedge.how == "ensemble" and hedge.auto and len(hedge.rows) >= 2
    assert hedge.summary["ensemble"] and Search(clipped, [short]).select("ensemble").rows == hedge.rows


def test_auto_on_a_short_record_compares_the_ensemble_with_the_single_best_on_validation():
    """auto_pick (issue 24): where the folds clip, both candidates are refined and validated; the
    ensemble is taken unless its validation NMAE is more than the margin above the single best's
    (margin -1: never; inf: always, the old rule by lengths alone), and the comparison carries both
    scores and whether their difference exceeds the spread. On a long record the same comparison. Search.select() reports the comparison in its summary."""
    from payloadctl.models.search import ensemble
    from payloadctl.models.search.select import AUTO_MARGIN, auto_pick

    grid = spec("dmdc", delays=range(1, 9), ranks=RankRange(1, 13), train=(30.0, 60.0, 90.0))
    short = delay_system_flight(160.0, seed=12)
    result = run([short], ["f"], grid)
    best = select(result, "best")
    mixed, single = ensemble(result, [short]), ensemble(result, [short], members=[best])
    how, pick, versus = auto_pick(result, [short], best)
    assert versus["ensemble_validation_nmae"] == mixed.validation_nmae and versus["best_validation_nmae"] == single.validation_nmae
    assert how == ("ensemble" if mixed.validation_nmae <= single.validation_nmae * (1 + AUTO_MARGIN) else "best")
    assert pick.rows == (mixed.rows if how == "ensemble" else [best])
    assert versus["told_apart"] == (abs(mixed.validation_nmae - single.validation_nmae)
                                    > max(mixed.validation_spread, single.validation_spread))
    assert auto_pick(result, [short], best, margin=-1.0)[:2][0] == "best"
    never = auto_pick(result, [short], best, margin=-1.0)[1]
    assert never.rows == [best] and never.validation_nmae == single.validation_nmae
    assert auto_pick(result, [short], best, margin=np.inf)[1].rows == mixed.rows
    assert Search(result, [short]).select().summary["auto_comparison"] == versus
    long = delay_system_flight(220.0, seed=12)
    long_result = run([long], ["f"], grid)
    assert auto_pick(long_result, [long], select(long_result, "best"))[2]["margin"] == AUTO_MARGIN


def test_the_ensembles_refinements_can_be_left_out_one_at_a_time():
    """ensemble's `refine` (the benchmark's candidate families, issue 24): "none" keeps the longest
    training length's mean input (-0.034 on the known system, whose equilibrium input is 0) and the
    averaged rows; "offset" moves only the offset, to within 2e-3 of 0, and tests better; "rows" also
    changes the rows (the default)."""
    from payloadctl.models.search import ensemble

    flight = delay_system_flight(160.0, seed=12)
    result = run([flight], ["f"], spec("dmdc", delays=range(1, 9), ranks=RankRange(1, 13), train=(30.0, 60.0, 90.0)))
    best = [select(result, "best")]
    raw, offset = (ensemble(result, [flight], members=best, refine=r) for r in ("none", "offset"))
    rows = ensemble(result, [flight], members=best)
    assert raw.model.u_bar[0] == pytest.approx(-0.034, abs=2e-3) and abs(offset.model.u_bar[0]) < 2e-3
    np.testing.assert_array_equal(offset.model.A, raw.model.A)
    assert not np.allclose(rows.model.A, raw.model.A)
    assert offset.test_nmae < raw.test_nmae and offset.validation_nmae < raw.validation_nmae
    with pytest.raises(ValueError):
        ensemble(result, [flight], members=best, refine="both")


def test_the_refined_input_offset_recovers_the_true_one_and_the_default_pick_carries_it(tmp_path):
    """The known system's equilibrium input is 0, its mean training input -0.034 (net acceleration
    over the record): offset_correction moves u_bar to within 1e-3 of 0 and the test NMAE falls
    sevenfold. The default pick's model file has the refined offset and predict scores it as the
    search reported."""
    from payloadctl.models.refinement import refine_offset

    flight = delay_system_flight(160.0, seed=12)
    model = identify(flight, "dmdc", 4, 8, train_seconds=90.0)
    refined = refine_offset(model, flight)
    assert model.u_bar[0] == pytest.approx(-0.0338, abs=1e-3) and abs(refined.u_bar[0]) < 1e-3
    assert refined.options["input_offset"] == {"refined": True, "mean_input": model.u_bar.tolist()}
    assert score(refined, flight).nmae_mean < score(model, flight).nmae_mean / 5
    table = tmp_path / "flight.parquet"
    write_flight(table, delay_system_flight(220.0, seed=12))
    summary = run_cli("search", table, "--method", "dmdc", "--delays", "1:8", "--rank", "1:13", "--train-seconds", "30,60,90",
                      "-o", tmp_path / "s.parquet", "--model", tmp_path / "m.json", "--json").json()
    assert summary["select"] == "best" and summary["auto"] and len(summary["selected"]["ensemble"]) == 1
    assert summary["selected"]["test_nmae"] < summary["best"]["test_nmae"]
    predicted = run_cli("predict", tmp_path / "m.json", table, "-o", tmp_path / "p.parquet", "--json").json()
    assert predicted["nmae_mean"] == pytest.approx(summary["selected"]["test_nmae"], rel=1e-9)
    # the online input-disturbance estimate the pick's score applied is the model file's; predict can drop it
    from payloadctl.store.model import read_model

    estimate = summary["selected"]["online_offset"]
    assert estimate == read_model(tmp_path / "m.json").options["online_offset"] and estimate["gain"] == pytest.approx(1 / 3)
    plain = run_cli("predict", tmp_path / "m.json", table, "--no-online-offset", "--json").json()
    assert plain["nmae_mean"] != pytest.approx(predicted["nmae_mean"], rel=1e-6)


def test_the_ensemble_is_one_model_that_predict_scores_as_the_search_does(tmp_path):
    """--model of the ensemble pick: a model file with the largest member delay count, whose predict
    score is the search's test NMAE, and which export-mpc accepts (as an identified control model: the
    synthetic system is no pendulum)."""
    table = tmp_path / "flight.parquet"
    write_flight(table, delay_system_flight(160.0, seed=13))
    summary = run_cli("search", table, "--method", "dmdc", "--delays", "2:8", "--rank", "2:q", "--train-seconds", "30,60,90",
                      "--select", "ensemble", "-o", tmp_path / "s.parquet", "--model", tmp_path / "m.json", "--json").json()
    sel = summary["selected"]
    assert summary["select"] == "ensemble" and len(sel["ensemble"]) >= 2
    assert sel["delays"] == max(m["delays"] for m in sel["ensemble"]) and sel["max_eigenvalue_magnitude"] < 1.003
    predicted = run_cli("predict", tmp_path / "m.json", table, "-o", tmp_path / "p.parquet", "--json").json()
    assert predicted["nmae_mean"] == pytest.approx(sel["test_nmae"], rel=1e-9)
    # the controller is built on the single best validated model the file carries beside the ensemble
    best = summary["per_flight"]["flight"]["best"]
    assert summary["control_model"]["delays"] == best["delays"] and summary["control_model"]["rank"] == best["rank"]
    exported = run_cli("export-mpc", tmp_path / "m.json", "-o", tmp_path / "c.json", "--control-model", "identified",
                       "--json").json()
    assert exported["built_on"]["reason"].startswith(f"the single best validated model (q = {best['delays']}, ")


def test_select_on_test_reproduces_the_thesis_pick():
    """--select-on test picks what search picked before validation existed (recorded with the
    previous release on this flight): q = 8, p = 4, 30 s, mean NMAE 0.0828346..."""
    result = run([delay_system_flight(100.0, seed=4)], ["f"],
                    spec("dmdc", delays=range(2, 9), ranks=RankRange(2, None), train=(30.0, 60.0), select_on="test"))
    c = result.columns
    assert np.all(np.isnan(c["validation_nmae"]))
    for how in ("best", "elbow"):
        i = select(result, how)
        assert (c["delays"][i], c["rank"][i], c["train_seconds"][i]) == (8, 4, 30.0)
        assert c["nmae_mean"][i] == pytest.approx(0.08283460407668576, rel=1e-12)


def test_the_search_table_round_trips_both_columns(tmp_path):
    from payloadctl.store.search import write_search

    result = run([delay_system_flight(120.0, seed=14)], ["f"], spec("dmdc", delays=range(2, 5), ranks=RankRange(2, 6)))
    write_search(tmp_path / "s.parquet", result, {"select": "best", "select_on": "validation"}, [])
    rows, meta = read_search(tmp_path / "s.parquet")
    for name in ("nmae_mean", "nmae_spread", "validation_nmae", "validation_spread"):
        np.testing.assert_array_equal(rows[name].to_numpy(), result.columns[name])
    assert np.all(np.isfinite(rows["validation_nmae"])) and meta["scoring"]["select_on"] == "validation"
    assert meta["scoring"]["folds"] == 2


def test_cross_flight_validation_scores_each_fit_on_the_other_flight():
    flight, other = delay_system_flight(100.0, seed=15), delay_system_flight(100.0, seed=16)
    result = run([flight], ["f"], spec("dmdc", delays=range(2, 5), ranks=RankRange(2, 6), train=(30.0,)),
                    validate_on=other)
    c = result.columns
    i = select(result, "best")
    model = identify(flight, "dmdc", int(c["delays"][i]), int(c["rank"][i]), train_samples=int(c["train_samples"][i]))
    from payloadctl.models import protocol as P

    whole = P.Windows("honest", (0, len(other)), (0, len(other)), (0, len(other)), (0, len(other)), 0)
    starts = P.rollout_starts(whole, int(c["delays"][i]), P.samples_for(20.0, TS), 10)
    ref = score(model, other, start_seconds=list(starts * TS))
    y = other.data[["vn", "swing_n"]].to_numpy()
    scale = y.max(axis=0) - y.min(axis=0)
    expected = np.mean(np.mean(np.abs(ref.predicted - ref.measured), axis=1) / scale)
    assert c["validation_nmae"][i] == pytest.approx(expected, rel=1e-9)


def test_validation_scores_equal_a_refit_on_each_fold_normalised_over_the_training_span():
    """validation_nmae is the mean over folds of a plain refit on each fold's fit window (its own
    u_bar) scored on the fold's validation window, every fold normalised by the output range over
    the whole training span (a quiet fold's own tiny range would dominate the mean)."""
    from payloadctl.models import protocol as P
    from payloadctl.models.dmdc import fit_dmdc
    from payloadctl.models.fitting import output_factors, unscale
    from payloadctl.models.metrics import nmae, output_range
    from payloadctl.models.rollout import delay_states, run_rollouts

    flight = delay_system_flight(160.0, seed=17)
    grid = spec("dmdc", delays=range(2, 7), ranks=RankRange(2, 13), train=(30.0, 60.0))
    c = run([flight], ["f"], grid).columns
    y, u = flight.data[["vn", "swing_n"]].to_numpy(), flight.data[["an_sp"]].to_numpy()
    span = P.split(len(y), TS, "honest")
    scale = output_range(y, span.train)
    assert not np.allclose(scale, output_range(y, (span.train[1] - 1000, span.train[1])))
    horizon, factors = P.samples_for(20.0, TS), output_factors(["vn", "swing_n"], "degrees")
    for i in (0, 7, len(c["delays"]) // 2, len(c["delays"]) - 1):
        q, p, n = int(c["delays"][i]), int(c["rank"][i]), int(c["train_samples"][i])
        folds = []
        for fold in P.validation_folds(span, n, P.samples_for(30.0, TS), 2):
            u_bar = u[fold.train[0]:fold.train[1]].mean(axis=0)
            a_scaled, b_scaled, _ = fit_dmdc(y[fold.train[0]:fold.train[1]] * factors,
                                             u[fold.train[0]:fold.train[1]] - u_bar, q, p)
            a, b = unscale(a_scaled, b_scaled, factors)
            starts = P.rollout_starts(fold, q, horizon, 5)
            predicted, measured = run_rollouts(a, b, delay_states(y, starts, q), y, u - u_bar, starts, horizon)
            folds.append(np.mean(nmae(predicted, measured, scale)))
        assert c["validation_nmae"][i] == pytest.approx(np.mean(folds), rel=1e-8)


def test_three_outputs_take_lapacks_spectral_radius_in_the_kernels():
    """With more than two outputs the kernels' polynomial radius does not apply: every combination's
    radius comes from LAPACK (kernels.score_rows fills them in) and equals the refit's."""
    base = delay_system_flight(100.0, seed=4)
    rng = np.random.default_rng(4)
    table = base.data.assign(ve=0.5 * base.data["vn"] + 0.002 * rng.standard_normal(len(base.data)))
    flight = Flight(table, base.meta)
    outputs = ("vn", "swing_n", "ve")
    result = run([flight], ["f"], SearchSpec("dmdc", (2, 3), RankRange(2, 5), (30.0,), outputs, ("an_sp",)))
    c = result.columns
    assert len(c["delays"]) == 8 and np.all(np.isfinite(c["max_eigenvalue_magnitude"]))
    for i in range(len(c["delays"])):
        model = identify(flight, "dmdc", int(c["delays"][i]), int(c["rank"][i]), outputs=list(outputs),
                         train_samples=int(c["train_samples"][i]))
        np.testing.assert_allclose(c["max_eigenvalue_magnitude"][i], model.eigenvalue_magnitudes[0], rtol=1e-9)
