"""``omniform compare``: same seeded trials, a table that agrees with each run's own summary."""

import csv
import io
import json

import numpy as np
import pytest
from typer.testing import CliRunner

from omniform.cli import EXIT_BAD_INPUT, app
from omniform.comparison import COMPARE_COLUMNS, compare_estimators
from omniform.scenarios import load_scenario
from omniform.simulation import simulate

runner = CliRunner()


def test_rows_agree_with_simulate_and_the_bound_is_below_the_error():
    sc = load_scenario("paper-sim", ["duration=8", "estimator.pf.particles=100"])
    res = compare_estimators(sc, ["ekf", "pf"], trials=3, seed=4)
    assert res.meta["paths"] == {"ekf": "compiled", "pf": "numpy"}
    for kind in ("ekf", "pf"):
        ref = simulate(sc.model_copy(update={"estimator": sc.estimator.model_copy(update={"kind": kind})}),
                       trials=3, seed=4)
        summ = ref.summary()["segments"]
        rows = [r for r in res.rows if r["estimator"] == kind and r["tract"] != "all"]
        assert len(rows) == len(summ)
        for r, s in zip(rows, summ):
            assert r["rho_error_rms"] == pytest.approx(s["rho_error_rms"], rel=1e-8)
            assert r["formation_error_rms"] == pytest.approx(s["formation_error_rms"], rel=1e-8)
            assert r["nees_in_band"] == pytest.approx(s["nees_in_band"], abs=2 / 400)
            assert r["nees_in_band"] + r["nees_above_band"] + r["nees_below_band"] == pytest.approx(1.0)
            assert r["rms_over_pcrb"] > 1.0  # no estimator beats the bound
        sel = ref.tract_of_sample() == 0
        anis = ref.nis[:, sel].mean() / 2
        assert rows[0]["anis"] == pytest.approx(anis, rel=1e-6)
        np.testing.assert_allclose(res.series[kind]["rho_bound"], np.sqrt(ref.pcrb[..., 0, 0].mean(-1)), rtol=1e-6)


def test_cli_writes_table_json_csv_and_figures(tmp_path):
    out = tmp_path / "cmp"
    r = runner.invoke(app, ["compare", "--estimators", "ekf,mp-ekf", "--trials", "2", "--set", "duration=4",
                            "--out", str(out)])
    assert r.exit_code == 0, r.output
    assert "mp-ekf" in r.output and "RMS/√PCRB" in r.output
    data = json.loads((out / "compare.json").read_text())
    assert data["meta"]["estimators"] == ["ekf", "mp-ekf"]
    rows = list(csv.reader(io.StringIO((out / "compare.csv").read_text())))
    assert tuple(rows[0]) == COMPARE_COLUMNS
    assert len(rows) - 1 == len(data["rows"]) == 2 * (1 + 1)  # one tract in 4 s, plus "all"
    assert (out / "compare_nees.png").stat().st_size > 0 and (out / "compare_rms_pcrb.png").stat().st_size > 0


def test_cli_refuses_unknown_estimators(tmp_path):
    r = runner.invoke(app, ["compare", "--estimators", "ekf,kalman9", "--out", str(tmp_path / "x")])
    assert r.exit_code == EXIT_BAD_INPUT
    assert "kalman9" in r.output


def test_cli_refuses_a_sensor_without_noise_model(tmp_path):
    r = runner.invoke(app, ["compare", "--scenario", "paper-experiment", "--out", str(tmp_path / "x")])
    assert r.exit_code == EXIT_BAD_INPUT
    assert "noisy-angle sensor" in r.output
