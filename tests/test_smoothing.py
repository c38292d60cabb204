"""smooth(): MATLAB smoothdata semantics (thesis-protocol.md step 2), checked against direct fits."""

import numpy as np
import pandas as pd
import pytest

from payloadctl.errors import DataError, SettingError
from payloadctl.smoothing import loess_weights, smooth, window_offsets
from payloadctl.store.flight import read_flight, write_flight
from payloadctl.table import Flight, new_meta


def direct_loess(y, i, lo, hi):
    """Tricube-weighted quadratic least squares on samples lo..hi-1, evaluated at i."""
    idx = np.arange(lo, hi)
    d = (idx - i).astype(float)
    w = (1 - np.abs(d / np.abs(d).max()) ** 3) ** 3
    X = np.vander(d, 3, increasing=True)
    sw = np.sqrt(w)
    coef, *_ = np.linalg.lstsq(X * sw[:, None], y[idx] * sw, rcond=None)
    return coef[0]


def test_window_offsets_even_is_half_before_half_minus_one_after():
    assert window_offsets(20).tolist() == list(range(-10, 10))
    assert window_offsets(5).tolist() == [-2, -1, 0, 1, 2]


def test_loess_matches_direct_weighted_fit_interior_and_ends():
    rng = np.random.default_rng(1)
    y = np.cumsum(rng.normal(size=200))
    s = smooth(y, "loess", 20)
    n = len(y)
    for i in [0, 3, 9, 10, 11, 50, 189, 190, 191, 195, 199]:
        if i < 10:
            lo = 0
        elif i > n - 10:
            lo = n - 20
        else:
            lo = i - 10
        assert s[i] == pytest.approx(direct_loess(y, i, lo, lo + 20), rel=1e-12, abs=1e-12), i
    # interior weights: the farthest sample (d = -10) has weight zero, so 19 contribute
    h = loess_weights(window_offsets(20).astype(float))
    assert h[0] == 0.0 and h.sum() == pytest.approx(1.0, abs=1e-14)


def test_loess_odd_window_and_quadratic_is_reproduced_exactly():
    t = np.arange(100.0)
    q = 0.3 * t**2 - 2 * t + 5
    np.testing.assert_allclose(smooth(q, "loess", 7), q, rtol=1e-10)
    y = np.sin(t / 5) + np.random.default_rng(2).normal(0, 0.1, 100)
    s = smooth(y, "loess", 7)
    assert s[40] == pytest.approx(direct_loess(y, 40, 37, 44), rel=1e-12)
    assert s[1] == pytest.approx(direct_loess(y, 1, 0, 7), rel=1e-12)


def test_gaussian_matches_matlab_documented_example():
    # MATLAB Answers 406563: smoothdata(g, 'gaussian', 5) as printed by MATLAB R2017a
    g = np.array([0.27, -0.13, 0.3, -0.1, -0.12, -0.01, -0.21, -0.13, -0.11, -0.05, -0.26, 0.04])
    matlab = [0.1330, 0.0861, 0.0728, -0.0039, -0.0703, -0.0971, -0.1313, -0.1338, -0.1139, -0.1154, -0.1196, -0.0715]
    np.testing.assert_allclose(smooth(g, "gaussian", 5), matlab, atol=5e-5)


def test_gaussian_even_window_truncated_and_renormalised():
    y = np.random.default_rng(3).normal(size=50)
    s = smooth(y, "gaussian", 6)
    d = np.arange(-3, 3)
    k = np.exp(-(d**2) / (2 * 1.2**2))
    assert s[20] == pytest.approx(np.sum(k * y[17:23]) / k.sum(), rel=1e-13)
    assert s[0] == pytest.approx(np.sum(k[3:] * y[0:3]) / k[3:].sum(), rel=1e-13)
    assert s[49] == pytest.approx(np.sum(k[:4] * y[46:50]) / k[:4].sum(), rel=1e-13)


def test_channels_are_smoothed_independently_and_none_sgolay():
    y = np.random.default_rng(4).normal(size=(80, 3))
    s = smooth(y, "loess", 20)
    for c in range(3):
        np.testing.assert_allclose(s[:, c], smooth(y[:, c], "loess", 20), rtol=0, atol=1e-14)
    np.testing.assert_array_equal(smooth(y, "none", 1), y)
    from scipy.signal import savgol_filter

    np.testing.assert_allclose(smooth(y, "sgolay", 11), savgol_filter(y, 11, 2, axis=0), rtol=1e-12)


def test_bad_input_raises_data_error():
    y = np.ones(30)
    y[12] = np.nan
    with pytest.raises(DataError, match="sample 12"):
        smooth(y, "loess", 20)
    with pytest.raises(SettingError, match="unknown smoothing method") as err:
        smooth(np.ones(30), "lowess", 20)
    assert err.value.setting == "method"
    with pytest.raises(DataError, match="odd window"):
        smooth(np.ones(30), "sgolay", 10)


def _table(tmp_path, n=300, nan_at=None):
    t = np.arange(n) * 0.03
    rng = np.random.default_rng(5)
    cols = {"time": t}
    for c in ["vn", "ve", "vd", "vn_sp", "ve_sp", "vd_sp", "an_sp", "ae_sp", "ad_sp", "swing_n", "swing_e", "hover_thrust"]:
        cols[c] = np.sin(t) + rng.normal(0, 0.1, n)
    cols["hover_thrust"] = 0.3 + 0.1 * cols["hover_thrust"]  # normalised thrust: within [0, 1]
    if nan_at is not None:
        cols["swing_n"][nan_at] = np.nan
    flight = Flight(pd.DataFrame(cols), new_meta(0.03, {"name": "test.ulg", "sha256": "0", "format": "ulog"}))
    path = tmp_path / "flight.parquet"
    write_flight(path, flight)
    return path, cols


def test_cli_smooth_applies_state_and_input_smoothers(tmp_path, cli):
    path, cols = _table(tmp_path)
    out = tmp_path / "smooth.parquet"
    r = cli("smooth", path, "-o", out, "--input-window", "6", "--json")
    assert r.json()["state_method"] == "loess"
    f = read_flight(out)
    np.testing.assert_allclose(f.data["swing_n"], smooth(cols["swing_n"], "loess", 20), rtol=1e-13)
    np.testing.assert_allclose(f.data["an_sp"], smooth(cols["an_sp"], "gaussian", 6), rtol=1e-13)
    np.testing.assert_array_equal(f.data["hover_thrust"], cols["hover_thrust"])
    np.testing.assert_array_equal(f.data["vn_sp"], cols["vn_sp"])
    assert f.meta["history"][-1]["stage"] == "smooth"
    assert f.meta["history"][-1]["params"] == {"state_method": "loess", "state_window": 20, "input_method": "gaussian", "input_window": 6}


def test_cli_smooth_nan_names_column_and_time(tmp_path, cli):
    path, _ = _table(tmp_path, nan_at=100)
    out = tmp_path / "smooth.parquet"
    r = cli("smooth", path, "-o", out, check=3)
    assert "swing_n" in r.stderr and "t = 3" in r.stderr
    assert not out.exists()
