"""fit-dmdc, fit-havok and predict as a user runs them: files, JSON, determinism, white box, errors."""

import numpy as np
import pytest

from payloadctl.store.estimates import write_length_estimate, write_mass_estimate
from payloadctl.store.flight import write_flight
from payloadctl.store.model import read_model, read_prediction

from conftest import run_cli


class Result:
    def __init__(self, code, out, err):
        self.code, self.stdout, self.stderr = code, out, err

    def json(self):
        import json

        return json.loads(self.stdout)


@pytest.fixture
def cli(capsys):
    """Run `payloadctl ARGS` in this process (as main() does for the console script); check the exit code."""
    from payloadctl.cli import main

    def invoke(*args, check=0):
        capsys.readouterr()
        try:
            main([str(a) for a in args])
            code = 0
        except SystemExit as exc:
            code = exc.code or 0
        out, err = capsys.readouterr()
        assert code == check, f"payloadctl {' '.join(map(str, args))} exited {code}, expected {check}\n{err}"
        return Result(code, out, err)

    return invoke


@pytest.fixture(scope="module")
def table(tmp_path_factory):
    """A smoothed 130 s simulated flight (single pendulum, l = 1 m, m_p = 0.2 kg) on disk."""
    from payloadctl.sim import SimParams, random_step_schedule, simulate
    from payloadctl.smoothing import smooth_flight

    result = simulate(SimParams(payload="single", length=1.0, mass=0.2), random_step_schedule(130, seed=5),
                      duration=130.0, seed=5)
    path = tmp_path_factory.mktemp("flight") / "smooth.parquet"
    write_flight(path, smooth_flight(result.to_flight(ts=0.03), "loess", 20, "gaussian", 8))
    return path


def test_fit_predict_plot_and_deterministic_files(table, tmp_path):
    fit = run_cli("fit-havok", table, "-q", "30", "-p", "20", "--train-seconds", "60", "-o", tmp_path / "a.json", "--json").json()
    assert fit["train"] == {"samples": 2000, "start_s": 50.31, "stop_s": 110.31} and fit["test"]["samples"] == 1667
    assert fit["spectral_radius"] <= 1.0 + 1e-9 and fit["protocol"] == "honest"
    run_cli("fit-havok", table, "-q", "30", "-p", "20", "--train-seconds", "60", "-o", tmp_path / "b.json")
    assert (tmp_path / "a.json").read_bytes() == (tmp_path / "b.json").read_bytes()
    model = read_model(tmp_path / "a.json")
    assert model.method == "havok" and model.A.shape == (60, 60) and model.options["stabilise"] is True

    out = run_cli("predict", tmp_path / "a.json", table, "-o", tmp_path / "p.parquet", "--plot", tmp_path / "p.png", "--json").json()
    assert set(out["nmae"]) == {"vn", "swing_n"} and out["nmae"]["swing_n"] < 0.05
    assert out["nmae_mean"] == pytest.approx(np.mean(list(out["nmae"].values())), rel=1e-12)
    assert len(out["starts_s"]) == 10 and out["starts_s"][0] == pytest.approx(29 * 0.03)
    frame, meta = read_prediction(tmp_path / "p.parquet")
    assert len(frame) == 10 * 666 and {"run", "step", "time", "vn", "vn_predicted", "swing_n_predicted"} <= set(frame)
    first = frame[frame["step"] == 0]
    np.testing.assert_array_equal(first["vn"], first["vn_predicted"])  # rollouts start from the measurement
    err = np.abs(frame["swing_n"] - frame["swing_n_predicted"]).groupby(frame["run"]).mean() / meta["scale"][1]
    assert err.mean() == pytest.approx(out["nmae"]["swing_n"], rel=1e-12)
    assert (tmp_path / "p.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_predict_at_given_starts_and_horizon(table, tmp_path, cli):
    cli("fit-dmdc", table, "-q", "10", "-p", "12", "--train-samples", "1500", "-o", tmp_path / "m.json")
    out = cli("predict", tmp_path / "m.json", table, "--start-seconds", "3,20.01", "--horizon-seconds", "10", "--json").json()
    assert out["starts_s"] == [3.0, 20.01] and out["horizon_samples"] == 333


def test_whitebox_prediction_from_estimate_files(table, tmp_path, cli):
    write_mass_estimate(tmp_path / "mass.json", {"payload_mass_kg": 0.2, "std_kg": 0.01, "vehicle_mass_kg": 0.796})
    common = {"method": "regression", "peaks_hz": [0.55], "vehicle_mass_kg": 0.796, "payload_mass_kg": 0.2}
    write_length_estimate(tmp_path / "len.json", {"cable_length_m": 1.0, "effective_length_m": 1.0, "damping_per_s": 0.05, **common})
    write_length_estimate(tmp_path / "bad.json", {"cable_length_m": 0.6, "effective_length_m": 0.6, "damping_per_s": None, **common})
    good = cli("predict", "--whitebox", table, "--mass-estimate", tmp_path / "mass.json",
                   "--length-estimate", tmp_path / "len.json", "--json").json()
    bad = cli("predict", "--whitebox", table, "--mass-estimate", tmp_path / "mass.json",
                  "--length-estimate", tmp_path / "bad.json", "--json").json()
    assert good["model"] == "whitebox" and good["whitebox"]["length"] == 1.0
    assert good["nmae"]["swing_n"] < 0.1 and bad["nmae"]["swing_n"] > 1.5 * good["nmae"]["swing_n"]
    usage = cli("predict", "--whitebox", table, "--mass-estimate", tmp_path / "mass.json", check=2)
    assert "--length-estimate" in usage.stderr


@pytest.mark.parametrize(
    "args, code, message",
    [
        (["fit-dmdc", "{table}", "-q", "40", "-p", "90", "--train-samples", "200"], 3, "rank 90 exceeds what the data allow"),
        (["fit-dmdc", "{table}", "-q", "300", "-p", "2", "--train-samples", "200"], 3, "too few for 300 delays"),
        (["fit-havok", "{table}", "-q", "4", "-p", "2", "--train-samples", "200", "--train-seconds", "9"], 2, "not both"),
        (["fit-dmdc", "{table}", "-q", "4", "-p", "4", "--outputs", "vn,hover_thrust_x"], 3, "hover_thrust_x"),
        (["fit-dmdc", "{tmp}/absent.parquet", "-q", "4", "-p", "4"], 3, "file not found"),
        (["fit-dmdc", "{table}", "-q", "4", "-p", "4", "--protocol", "insample"], 2, "unknown protocol"),
        (["predict", "{tmp}/m.json", "{table}"], 3, "not a JSON file"),
        (["predict", "{table}"], 2, "MODEL TABLE"),
    ],
)
def test_bad_input_exits_with_a_one_line_reason(table, tmp_path, cli, args, code, message):
    (tmp_path / "m.json").write_bytes(b"\xff\xfe not json")
    argv = [a.format(table=table, tmp=tmp_path) for a in args] + ["-o", tmp_path / "out.json"] * (args[0] != "predict")
    result = cli(*argv, check=code)
    assert message in " ".join(result.stderr.split()) and "Traceback" not in result.stderr
    assert not (tmp_path / "out.json").exists()


def test_nan_in_the_training_data_exits_3(table, tmp_path):
    """Through a subprocess, as a user sees it: one line, exit 3, no output file."""
    from payloadctl.store.flight import read_flight

    flight = read_flight(table)
    flight.data.loc[2500, "swing_n"] = np.nan
    write_flight(tmp_path / "nan.parquet", flight)
    result = run_cli("fit-dmdc", tmp_path / "nan.parquet", "-q", "5", "-p", "5", "-o", tmp_path / "m.json", check=3)
    assert "NaN" in result.stderr and not (tmp_path / "m.json").exists()
