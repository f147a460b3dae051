"""The outback mission flown closed-loop in simulated time."""

import json

import numpy as np
import pytest

from vitlctl.config import compose
from vitlctl.evaluation import PAPER_MAE
from vitlctl.pipeline import run_flight
from vitlctl.records import read_topics


@pytest.fixture(scope="module")
def outback_truth(tmp_path_factory):
    out = tmp_path_factory.mktemp("outback_truth")
    return run_flight(compose(["perception=oracle", "+mission=outback", "estimator=truth"]), out)


def test_control_with_perfect_state_is_a_small_fraction_of_the_paper(outback_truth):
    m = outback_truth.metrics
    assert m["stop_reason"] == "mission_complete"
    for q in ("position", "velocity", "attitude_deg"):
        assert m["control"][q]["mae"] < 0.1 * PAPER_MAE["control"][q], (q, m["control"][q])
        assert m["estimation"][q]["mae"] == 0.0


def test_run_folder_holds_config_log_and_metrics(outback_truth):
    out = outback_truth.out_dir
    assert "name: outback" in (out / "config.yaml").read_text()
    m = json.loads((out / "metrics.json").read_text())
    for part in ("estimation", "control"):
        for q in ("position", "velocity", "attitude_deg"):
            assert set(m[part][q]) == {"mse", "rmse", "mae"}
    assert m["duration_s"] > 90 and m["wall_s"] > 0
    topics = read_topics(out / "flight.mcap")
    assert set(topics) == {"truth", "imu", "mocap", "desired", "estimate", "command", "fix", "events"}
    n = len(topics["truth"]["t"])
    assert n == int(round(m["duration_s"] / 0.005)) + 1
    assert outback_truth.topic_counts["truth"] == n
    # mocap arrives 5 ms after capture
    mc = topics["mocap"]
    assert np.allclose(mc["t_arrival"] - mc["t"], 0.005, atol=1e-9)
    # the log reproduces the printed metrics
    from vitlctl.evaluation import align, evaluate

    again = evaluate(align(topics["truth"], topics["estimate"], topics["desired"], topics["command"], 0.005))
    assert np.isclose(again["control"]["position"]["mae"], m["control"]["position"]["mae"], rtol=1e-9)


def test_mocap_estimator_flies_the_mission(tmp_path):
    m = run_flight(compose(["perception=oracle", "+mission=outback", "estimator=mocap", "run.record=false"]), tmp_path).metrics
    assert m["stop_reason"] == "mission_complete"
    assert m["estimation"]["position"]["mae"] < 0.005
    assert m["control"]["position"]["mae"] < 0.1 * PAPER_MAE["control"]["position"]


def test_seed_reproducibility(tmp_path):
    a = run_flight(compose(["perception=oracle", "+mission=hover", "mission.hover_s=1", "run.record=false"]), tmp_path / "a").metrics
    b = run_flight(compose(["perception=oracle", "+mission=hover", "mission.hover_s=1", "run.record=false"]), tmp_path / "b").metrics
    c = run_flight(compose(["perception=oracle", "+mission=hover", "mission.hover_s=1", "run.record=false", "seed=7"]), tmp_path / "c").metrics
    assert a["estimation"] == b["estimation"] and a["control"] == b["control"]
    assert a["estimation"] != c["estimation"]


@pytest.mark.parametrize("abort_m, reason", [(3.0, "tracking_lost"), (0.0, "diverged")])
def test_a_vehicle_blown_away_is_stopped(tmp_path, abort_m, reason):
    """A 500 N upward force no controller can hold: the safety pilot takes over 3 m off the path, or, with that
    off, the run stops once the state leaves any sane range."""
    from vitlctl.config import compose
    from vitlctl.pipeline import run_flight

    cfg = compose(["perception=oracle", "+mission=hover", "mission.hover_s=30", "estimator=truth", "run.record=false",
                   "hardware.plant.disturbance_force_n=[0.0,0.0,500.0]", f"run.abort_tracking_error_m={abort_m}"])
    m = run_flight(cfg, tmp_path).metrics
    assert m["stop_reason"] == reason and m["duration_s"] < 30.0
