"""The estimators follow scikit-learn's contract (written here without scikit-learn): keyword
parameters with defaults stored as given, get_params/set_params, clone, a data-only fit, score
higher-is-better; Search.select leaves the Search as it was."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

import payloadctl as pc

FIXTURE = Path(__file__).resolve().parent.parent / "fixtures" / "single-l1.0-mp0.2.parquet"


def clone(estimator):
    """scikit-learn's clone: an unfitted estimator of the same class and parameters."""
    return type(estimator)(**estimator.get_params())


@pytest.fixture(scope="module")
def flight():
    return pc.smooth(pc.read_flight(FIXTURE))


@pytest.mark.parametrize("cls", [pc.DMDc, pc.HAVOK])
def test_parameters_are_stored_as_given_and_round_trip(cls):
    default = cls()  # every parameter has a default
    params = default.get_params()
    assert {"delays", "rank", "scaling", "ts", "protocol", "test_seconds"} <= set(params)
    assert clone(default).get_params() == params
    odd = cls(delays="7", rank=3.0)  # __init__ only stores: no conversion, no validation
    assert odd.get_params()["delays"] == "7" and odd.get_params()["rank"] == 3.0
    est = cls(delays=6, rank=5, test_seconds=15, horizon_seconds=5)
    assert est.set_params(rank=4) is est and est.get_params()["rank"] == 4 and est.rank == 4
    with pytest.raises(pc.SettingError, match="no parameter"):
        est.set_params(bogus=1)


@pytest.mark.parametrize("cls", [pc.DMDc, pc.HAVOK])
def test_a_clone_refits_the_same_model_and_score_is_higher_is_better(cls, flight):
    fitted = cls(delays=6, rank=5, test_seconds=15, horizon_seconds=5).fit(flight)
    twin = clone(fitted)
    assert not hasattr(twin, "model_")  # a clone is unfitted
    np.testing.assert_array_equal(twin.fit(flight).A_, fitted.A_)
    rebuilt = clone(type(fitted).from_model(fitted.model_)).fit(flight)  # a model's own parameters refit it
    np.testing.assert_array_equal(rebuilt.A_, fitted.A_)
    error = fitted.nmae(flight)
    assert 0.0 < error < 1.0 and fitted.score(flight) == -error
    assert fitted.A_ is fitted.model_.A and fitted.u_bar_ is fitted.model_.u_bar  # views of the one model
    with pytest.raises(AttributeError):
        fitted.A_ = np.zeros((1, 1))


def test_select_does_not_change_the_search(flight):
    found = pc.search(flight, "dmdc", delays=range(2, 8), ranks=(2, 10), train_seconds=[10], test_seconds=15,
                      horizon_seconds=5, validation_seconds=6)
    before = dict(vars(found))
    best = found.select("best")
    elbow = found.select("elbow")
    assert vars(found) == before
    assert found.fit_selected(best).model_.delays == best.summary["delays"]
    assert found.fit_selected(elbow).model_.rank == elbow.summary["rank"]
