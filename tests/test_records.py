"""Records: MCAP round trip, recovery after SIGKILL, reports and sweep summaries."""

import csv
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from vitlctl import messages
from vitlctl.config import compose
from vitlctl.pipeline import run_flight
from vitlctl.records import McapRecorder, read_topics
from vitlctl.report import make_report


def sample_messages():
    rng = np.random.default_rng(3)
    r = np.linalg.qr(rng.normal(size=(3, 3)))[0]
    return {
        "truth": messages.State(0.5, rng.normal(size=3), rng.normal(size=3), r, rng.normal(size=3), rng.normal(size=4),
                                rng.normal(size=3), True),
        "imu": messages.ImuSample(0.5, rng.normal(size=3), rng.normal(size=3)),
        "mocap": messages.MocapPose(0.495, rng.normal(size=3), r),
        "fix": messages.PoseMeasurement(0.1, rng.normal(size=3), r, np.eye(6) * 0.01, "oracle", 1),
        "desired": messages.Desired(0.5, *(rng.normal(size=3) for _ in range(6)), "leg1"),
        "estimate": messages.Estimate(0.5, *(rng.normal(size=3) for _ in range(2)), r, rng.normal(size=3),
                                      rng.normal(size=3), rng.normal(size=12)),
        "command": messages.Command(0.5, 19.1, rng.normal(size=3), rng.normal(size=4), r, True),
        "estimate_cov": messages.Covariance(0.5, np.eye(15) * 1e-3),
        "status.fc": messages.Status(0.5, "fc", {"fixes": 3, "phase": "leg1"}),
        "image.0": messages.Image(0.2, 4, 0, rng.integers(0, 255, size=(48, 64, 3), dtype=np.uint8), rng.normal(size=3),
                                  r),
        "dkf": messages.FixOutcome(0.1, 0.5, "rejected", "gate", float("nan"), 1),
        "events": messages.Event(0.5, "frame_dropped", "frame 3: instance 1 busy"),
        "failsafe": messages.Failsafe(0.5, "vision_timeout", "land_here", np.zeros(3), "none", "no fix for 2 s"),
        "recording": messages.Recording(0.5, False, "/r/flight.mcap", 4096, "/r/flight.mcap: writing failed"),
    }


def test_every_message_type_round_trips(tmp_path):
    msgs = sample_messages()
    assert {type(m).__name__ for m in msgs.values()} == set(messages.MESSAGE_TYPES)
    rec = McapRecorder(tmp_path / "rt.mcap")
    for topic, m in msgs.items():
        rec(topic, m, 0.6)
    assert rec.close() == {**{t: 1 for t in msgs}, "camera/compressed": 1}
    back = read_topics(tmp_path / "rt.mcap")
    image = msgs.pop("image.0")  # logged as its metadata (JSON) and a JPEG on /camera/compressed
    assert np.array_equal(back["image.0"]["p_SC"][0], image.p_SC) and back["image.0"]["frame"][0] == 4
    for topic, m in msgs.items():
        cols = back[topic]
        assert np.isclose(cols["t_arrival"][0], 0.6)
        row = {k: v[0] for k, v in cols.items() if k != "t_arrival"}
        again = messages.from_dict(type(m), row)
        for name in messages.field_names(type(m)):
            a, b = getattr(m, name), getattr(again, name)
            if isinstance(a, np.ndarray):
                assert np.array_equal(a, b), (topic, name)  # JSON floats round-trip exactly
            elif isinstance(a, float) and np.isnan(a):
                assert np.isnan(b), (topic, name)  # NaN goes through JSON as null
            else:
                assert a == b, (topic, name)


def test_missing_file_is_one_line(tmp_path):
    with pytest.raises(FileNotFoundError, match="no such MCAP file"):
        read_topics(tmp_path / "nope.mcap")


def _fly_and_kill(run, whole_group: bool):
    """Start a flight, SIGKILL it mid-run (its writer process too if ``whole_group``)."""
    proc = subprocess.Popen(
        [sys.executable, "-m", "vitlctl.cli", "fly", "perception=oracle", "+mission=outback", f"hydra.run.dir={run}"],
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True,
    )
    mcap = run / "flight.mcap"
    deadline = time.time() + 120
    while time.time() < deadline and (not mcap.exists() or mcap.stat().st_size < 1_500_000):
        time.sleep(0.05)
    if whole_group:
        os.killpg(proc.pid, signal.SIGKILL)
    else:
        os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    deadline = time.time() + 30
    while time.time() < deadline and subprocess.run(["pgrep", "-s", str(proc.pid)], capture_output=True).stdout:
        time.sleep(0.1)  # the writer finishing the file
    assert mcap.stat().st_size >= 1_500_000
    return mcap


def _check_partial_log(topics):
    t = topics["truth"]["t"]
    assert len(t) > 1000 and np.all(np.diff(t) > 0)
    assert np.allclose(np.diff(t), 0.005)
    for name in ("imu", "estimate", "command", "desired"):
        assert abs(topics[name]["t"][-1] - t[-1]) < 0.5  # all topics up to the same point


def test_sigkill_of_the_flight_leaves_a_finished_log(tmp_path):
    mcap = _fly_and_kill(tmp_path / "killed", whole_group=False)
    _check_partial_log(read_topics(mcap))  # the writer process finished the file: a plain read works


def test_sigkill_of_everything_is_recovered_up_to_the_last_chunk(tmp_path):
    run = tmp_path / "crashed"
    mcap = _fly_and_kill(run, whole_group=True)
    with pytest.raises(Exception):
        read_topics(mcap)  # no summary: a plain read fails...
    _check_partial_log(read_topics(mcap, recover=True))  # ...a recovering read gets every complete chunk
    result = make_report(run)
    assert result["recovered"] is True
    assert result["metrics"]["control"]["position"]["mae"] < 0.5  # a sane table from the partial flight


@pytest.fixture(scope="module")
def short_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("short")
    return run_flight(compose(["perception=oracle", "+mission=outback", "mission.leg_length_m=2.0"]), out)


def test_report_recomputes_the_table_and_writes_the_figures(short_run):
    result = make_report(short_run.out_dir)
    for part in ("estimation", "control"):
        for q in ("position", "velocity", "attitude_deg"):
            assert np.isclose(result["metrics"][part][q]["mae"], short_run.metrics[part][q]["mae"], rtol=1e-9)
    names = {Path(p).name for p in result["figures"]}
    assert {"position.png", "velocity.png", "attitude.png", "trajectory_3d.png", "trajectory_views.png",
            "vision_timing.png", "consistency.png"} <= names
    for p in result["figures"]:
        assert Path(p).stat().st_size > 20_000  # real plots, not empty canvases
    assert 4.5 < result["timing"]["vision_rate_hz"] < 5.1
    assert abs(result["timing"]["delay_mean_s"] - 0.55) < 0.01


def test_cli_report_compares_runs(cli, short_run, tmp_path):
    r = cli("report", str(short_run.out_dir), str(short_run.out_dir), cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    assert "comparison (MAE)" in r.stdout
    r = cli("report", str(tmp_path / "missing"), cwd=tmp_path)
    assert r.returncode == 2 and "not a run folder" in r.stderr


def test_2x2_sweep_summary_has_four_rows(cli, tmp_path):
    sweep = tmp_path / "sweep"
    r = cli("fly", "perception=oracle", "-m", "+mission=hover", "mission.hover_s=0.5", "estimator=truth,mocap", "seed=0,1",
            "run.print_table=false", "hydra/launcher=cluster_local", f"hydra.sweep.dir={sweep}", cwd=tmp_path)
    assert r.returncode == 0, r.stderr[-2000:]
    rows = list(csv.DictReader(open(sweep / "summary.csv")))
    assert len(rows) == 4
    combos = {(row["estimator"], row["seed"]) for row in rows}
    assert combos == {("truth", "0"), ("truth", "1"), ("mocap", "0"), ("mocap", "1")}
    for row in rows:
        assert row["status"] == "ok" and row["stop_reason"] == "mission_complete" and row["error"] == ""
        assert float(row["ctl_pos_mae_m"]) < 0.01
    truth = [float(r_["est_pos_mae_m"]) for r_ in rows if r_["estimator"] == "truth"]
    assert truth == [0.0, 0.0]
    assert "sweep summary" in r.stdout


def test_ci_sweep_naive_is_worse_than_delayed_at_the_worst_case(cli, tmp_path):
    """The CI sweep over mocked hardware: DKF mode x fix delay (0.19 s and the paper's 0.55 s), short missions."""
    sweep = tmp_path / "ci"
    r = cli("fly", "perception=oracle", "-m", "+mission=outback", "mission.leg_length_m=3.0", "mission.hover_s=1.0",
            "estimator.mode=naive,delayed", "perception.inference_s=0.0,0.36", "run.record=false",
            "run.print_table=false", "hydra/launcher=joblib", f"hydra.sweep.dir={sweep}", cwd=tmp_path)
    assert r.returncode == 0, r.stderr[-2000:]
    rows = list(csv.DictReader(open(sweep / "summary.csv")))
    assert len(rows) == 4
    # every job flew and was evaluated: a crashed job (no metrics) or one stopped before take-off fails here
    stops = [row["stop_reason"] for row in rows]
    assert {row["status"] for row in rows} == {"ok"} and set(stops) <= {"mission_complete", "tracking_lost"}, stops
    assert all(row["est_pos_mae_m"] not in ("", None) and float(row["duration_s"]) > 10 for row in rows)
    by = {(row["estimator.mode"], row["perception.inference_s"]): row for row in rows}

    def err(mode, inference):
        return float(by[(mode, inference)]["est_pos_mae_m"])

    for mode in ("naive", "delayed"):
        assert by[(mode, "0.0")]["stop_reason"] == "mission_complete", mode  # at 0.19 s both fly the mission
    worst = by[("delayed", "0.36")]
    assert worst["stop_reason"] == "mission_complete" and float(worst["duration_s"]) > 50
    assert err("delayed", "0.36") < 0.066  # the paper's estimation MAE, at its 0.55 s worst case
    assert err("naive", "0.0") > err("delayed", "0.0")  # both complete: naive is already worse at 0.19 s
    # at 0.55 s naive is compared by what it flew before it stopped (or completed): much worse, and worse than at 0.19 s
    assert err("naive", "0.36") > 3 * err("delayed", "0.36")
    assert err("naive", "0.36") > err("naive", "0.0")