"""Vision in the loop: the closed loop with the sensor replaced by render -> detect."""

import json

import numpy as np
import pytest
from typer.testing import CliRunner

from omniform.cli import app
from omniform.scenarios import load_scenario
from omniform.simulation import SimulationResult, simulate

runner = CliRunner()


def test_experiment_scenario_parameters():
    sc = load_scenario("paper-experiment")
    assert sc.q == 1 and sc.dt == 0.1 and sc.followers.d == [0.2]
    assert sc.controller.k == [[0.5, 0.5]] and sc.estimator.initial_range_scale == 1.0
    np.testing.assert_allclose(sc.estimator.R_diag, [[9.1e-5, 9.1e-5]])
    np.testing.assert_allclose(sc.estimator.Q_diag, [[3e-5, 9e-5, 9e-5]])
    assert sc.sensor.vision.leader_camera.principal_point == [159.48, 123.70]
    assert sc.sensor.vision.follower_camera.principal_point == [172.89, 126.53]
    kinds = [(s.until, s.omega != 0) for s in sc.leader.segments]
    assert kinds == [(20.0, False), (55.0, True), (70.0, False)]


def test_vision_loop_matches_angle_loop_without_image_noise():
    """With clean images the vision sensor measures what the geometry says, so the loop
    behaves like the noise-free angle sensor."""
    over = ["duration=6", "sensor.vision.render={}", "sensor.vision.snapshot_times=[]"]
    vis = simulate(load_scenario("paper-experiment", over))
    ang = simulate(load_scenario("paper-experiment", over + ["sensor.kind=angles", "sensor.sigma=[0,0,0]"]))
    v = vis.extra["vision"]
    assert v["all"]["detection_rate"] == 1.0
    assert v["psi"]["rms_deg"] < 0.2 and v["xi"]["rms_deg"] < 0.5 and v["eta"]["rms_deg"] < 0.5
    err = np.degrees(np.abs(vis.y - ang.y)).max()
    assert err < 2.0
    np.testing.assert_allclose(vis.s_true[..., 0], ang.s_true[..., 0], atol=0.01)


def test_missing_blob_means_predict_only(monkeypatch):
    """A detection that fails makes y NaN; the estimate is then the prediction."""
    from omniform.vision import sensor as vs

    sc = load_scenario("paper-experiment", ["duration=1", "sensor.vision.snapshot_times=[]"])
    real = vs.VisionSensor.measure

    def drop_all(self, leader, followers, noise, rngs=None):
        m = real(self, leader, followers, noise, rngs)
        return vs.VisionMeasurement(
            y=np.full_like(m.y, np.nan), angles=m.angles, detected=np.zeros_like(m.detected),
            true_angles=m.true_angles, error=np.full_like(m.error, np.nan), area=m.area, frames=m.frames,
        )

    monkeypatch.setattr(vs.VisionSensor, "measure", drop_all)
    res = simulate(sc)
    assert np.isnan(res.y).all()
    assert res.extra["vision"]["all"]["detection_rate"] == 0.0
    assert res.extra["vision"]["all"]["missing"] == 3 * res.t.size
    # predict only: the covariance of rho grows monotonically
    assert np.all(np.diff(res.P[0, :, 0, 0, 0]) > 0)


@pytest.mark.slow
def test_paper_experiment_end_to_end(tmp_path):
    out = tmp_path / "exp"
    r = runner.invoke(app, ["simulate", "--scenario", "paper-experiment", "--out", str(out)])
    assert r.exit_code == 0, r.output
    summary = json.loads((out / "summary.json").read_text())
    v = summary["vision"]
    for name in ("xi", "psi", "eta"):
        assert v[name]["detection_rate"] == 1.0
        assert v[name]["rms_deg"] < 0.5 and abs(v[name]["bias_deg"]) < 0.2
    for name in ("fig6a_trajectory.png", "fig7a_rho_error.png", "fig7b_formation_error.png",
                 "fig7c_det_j.png", "fig_frames.png"):
        assert (out / name).stat().st_size > 5000
    assert len(list((out / "frames").glob("*.png"))) == 8
    res = SimulationResult.load(out)
    assert set(res.frames) == {0.0, 20.0, 40.0, 60.0}
    seg = summary["segments"]
    assert [s["kind"] for s in seg] == ["straight", "arc", "straight"]
    # observability: the range variance grows on the straight tracts and shrinks on the arc
    var = res.P[0, :, 0, 0, 0]
    t = res.t
    assert var[t == 20.0][0] > var[t == 0.0][0]
    assert var[t == 55.0][0] < 0.5 * var[t == 20.0][0]
    assert var[t == 70.0][0] > var[t == 55.0][0]
    # the follower reaches the formation on the arc and keeps it
    assert seg[1]["formation_error_rms"] < 0.03 and seg[2]["formation_error_rms"] < 0.03
    assert seg[1]["det_j_median_abs"] > 100 * seg[2]["det_j_median_abs"]
