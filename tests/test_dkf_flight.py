"""The DKF flying the outback mission on delayed oracle fixes at the paper's worst case."""

import pytest

from vitlctl.config import compose
from vitlctl.evaluation import PAPER_MAE
from vitlctl.pipeline import run_flight


@pytest.fixture(scope="module")
def flights(tmp_path_factory):
    out = {}
    for mode in ("delayed", "naive"):
        cfg = compose(["perception=oracle", "+mission=outback", "estimator=dkf", "perception=oracle", f"estimator.mode={mode}",
                       "run.record=false"])
        out[mode] = run_flight(cfg, tmp_path_factory.mktemp(mode)).metrics
    return out


def test_worst_case_timing_is_what_the_paper_flew(flights):
    tm = flights["delayed"]["timing"]
    assert abs(tm["delay_mean_s"] - 0.55) < 0.01
    assert abs(tm["vision_rate_hz"] - 5.0) < 0.1
    assert tm["dropped"] <= 2


def test_delayed_filter_beats_the_paper(flights):
    m = flights["delayed"]
    assert m["stop_reason"] == "mission_complete"
    for q in ("position", "velocity", "attitude_deg"):
        assert m["estimation"][q]["mae"] < PAPER_MAE["estimation"][q], (q, m["estimation"][q])
        assert m["control"][q]["mae"] < PAPER_MAE["control"][q], (q, m["control"][q])
    c = m["consistency"]
    assert c["fixes_applied"] > 450 and c["rejected"]["gate"] <= 3
    assert c["dof"] == 9 and c["nees_bounds95"][0] < 9 < c["nees_bounds95"][1]
    assert c["nees_mean"] < 3 * 9  # near-consistent over a whole flight (correlated samples, model mismatch)


def test_naive_fusion_is_clearly_worse(flights):
    d, n = flights["delayed"], flights["naive"]
    assert d["stop_reason"] == "mission_complete"
    # treating 0.55 s old fixes as current: the gate rejects them, the filter dead-reckons and the vehicle
    # leaves its path during the climb; the safety stop (run.abort_tracking_error_m, 3 m) ends the flight
    assert n["stop_reason"] == "tracking_lost" and n["duration_s"] < 30.0
    assert n["estimation"]["position"]["mae"] > 3 * d["estimation"]["position"]["mae"]
