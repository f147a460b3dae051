"""The DKF flying on delayed oracle fixes at the paper's worst case: over many seeds, and consistency that can fail.

The Monte-Carlo flights are a shortened outback (3 m legs, 1 s hovers: 38 s of flight) so that three
covariance scalings over 6 seeds each fit the suite; ``vitlctl bench accuracy`` flies the full mission.
"""

import numpy as np
import pytest

from vitlctl.accuracy import run_flights, summarise
from vitlctl.config import compose
from vitlctl.evaluation import PAPER_MAE, consistency_of
from vitlctl.pipeline import run_flight

SHORT = ["+mission=outback", "mission.leg_length_m=3.0", "mission.hover_s=1.0", "perception=oracle"]
SEEDS = list(range(6))


@pytest.fixture(scope="module")
def monte_carlo():
    """6 seeds each with the fixes' covariance as reported (honest), halved and doubled (one pool of 18 flights)."""
    scales = (1.0, 0.5, 2.0)
    done = run_flights([([*SHORT, f"perception.reported_cov_scale={sc}"], s) for sc in scales for s in SEEDS], 2)
    out = {}
    for i, scale in enumerate(scales):
        part = done[i * len(SEEDS):(i + 1) * len(SEEDS)]
        out[scale] = summarise([r for r, _ in part], [ser for _, ser in part])
    return out


@pytest.fixture(scope="module")
def outback(tmp_path_factory):
    out = {}
    for mode in ("delayed", "naive"):
        cfg = compose(["+mission=outback", "perception=oracle", f"estimator.mode={mode}", "run.record=false"])
        out[mode] = run_flight(cfg, tmp_path_factory.mktemp(mode))
    return out


def test_worst_case_timing_is_what_the_paper_flew(outback):
    tm = outback["delayed"].metrics["timing"]
    assert abs(tm["delay_mean_s"] - 0.55) < 0.01
    assert abs(tm["vision_rate_hz"] - 5.0) < 0.1
    assert tm["dropped"] <= 2


def test_every_seed_completes_and_beats_the_paper(monte_carlo):
    s = monte_carlo[1.0]
    assert s["completion_rate"] == 1.0, s["stop_reasons"]
    for key, part, q in (("est_pos_m", "estimation", "position"), ("est_vel_mps", "estimation", "velocity"),
                         ("est_att_deg", "estimation", "attitude_deg"), ("ctl_pos_m", "control", "position"),
                         ("ctl_vel_mps", "control", "velocity"), ("ctl_att_deg", "control", "attitude_deg")):
        assert s["metrics"][key]["worst"] < PAPER_MAE[part][q], (key, s["metrics"][key])
    assert s["metrics"]["filter_resets"]["worst"] == 0  # a healthy filter never needs its lock-out reset


def test_monte_carlo_nees_passes_for_the_honest_covariance_and_fails_when_it_is_off_by_two(monte_carlo):
    honest, over, under = (monte_carlo[k]["monte_carlo_nees"] for k in (1.0, 0.5, 2.0))
    assert honest["runs"] == len(SEEDS) and honest["dof"] == 9 and honest["times"] > 500
    # the oracle's fixes are drawn anew for every seed (independent runs): it passes both tests
    assert honest["consistent"] and honest["band_ok"] and honest["mean_ok"], honest
    for off in (over, under):
        assert not off["band_ok"] and not off["mean_ok"], off  # both tests fail it
    # fixes claiming half their true covariance: the filter is over-confident, its NEES far above the band
    assert not over["consistent"] and over["anees_median"] > honest["band_per_time"][1], over
    # ... twice their covariance: under-confident, below it
    assert not under["consistent"] and under["anees_median"] < honest["band_per_time"][0], under
    assert over["inside_fraction"] < 0.5 and under["inside_fraction"] < 0.5


def test_one_flight_nees_bounds_count_its_correlated_samples(outback):
    c = outback["delayed"].metrics["consistency"]
    assert c["dof"] == 9 and c["samples"] > 1500
    # 2,000 samples of a slowly changing error are worth far fewer independent ones: wider, honest bounds
    assert 10 < c["effective_samples"] < 0.2 * c["samples"]
    naive_bounds = consistency_of(np.full(c["samples"], 9.0))["nees_bounds95"]  # a constant series: no correlation
    assert c["nees_bounds95"][1] - c["nees_bounds95"][0] > 3 * (naive_bounds[1] - naive_bounds[0])


def test_naive_fusion_is_clearly_worse(outback, monte_carlo):
    d, n = outback["delayed"].metrics, outback["naive"].metrics
    assert d["stop_reason"] == "mission_complete"
    # treating 0.55 s old fixes as current: the gate rejects a third of them (45 of 140 measured) and the
    # estimate lags the motion by the delay: 8x the delayed filter's error, worse than the paper's 0.066 m.
    # (Before the resting update the naive filter also started the climb on a velocity drifted on the deck and
    # lost tracking at 21.7 s; the resting update holds it still there, so it flies the mission, badly.)
    assert n["estimation"]["position"]["mae"] > max(3 * monte_carlo[1.0]["metrics"]["est_pos_m"]["worst"], 0.066)
    assert n["consistency"]["rejected"]["gate"] > 20 and d["consistency"]["rejected"]["gate"] <= 2
