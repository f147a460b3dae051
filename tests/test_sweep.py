"""Sweeps: a failing job is a ``failed`` row of ``summary.csv`` with its one-line error, and the other jobs run."""

import csv
import json
import socket

import pytest
import typer
import yaml
from rich.console import Console

from vitlctl.config import ConfigError
from vitlctl.config.runtime import RealtimeRuntimeConfig
from vitlctl.sweep import ERROR_FILE, NOT_FINISHED, job_rows, run_job, write_summary


def _job(sweep, num, overrides, metrics=None, error=None):
    d = sweep / str(num)
    (d / ".hydra").mkdir(parents=True)
    (d / ".hydra" / "overrides.yaml").write_text(yaml.safe_dump(overrides))
    if metrics is not None:
        (d / "metrics.json").write_text(json.dumps(metrics))
    if error is not None:
        (d / ERROR_FILE).write_text(error)
    return d


def _metrics(stop, est_pos):
    part = {q: {"mae": v} for q, v in (("position", est_pos), ("velocity", 0.02), ("attitude_deg", 1.5))}
    return {"stop_reason": stop, "duration_s": 42.5, "estimation": part, "control": part,
            "consistency": {"nees_mean": 9.1, "fixes_applied": 120}}


def test_summary_rows_carry_status_stop_reason_and_error(tmp_path):
    sweep = tmp_path / "sweep"
    _job(sweep, 0, ["seed=0"], _metrics("mission_complete", 0.05))
    _job(sweep, 1, ["seed=1"], error="runtime.base_port: port 5600 already in use\nTraceback ...\n")
    _job(sweep, 2, ["seed=2"])  # killed: neither file
    _job(sweep, 10, ["seed=3"], _metrics("tracking_lost", 0.9))  # job order is numeric: 10 after 2
    out = Console(width=200, record=True)
    path = write_summary(sweep, out)
    rows = list(csv.DictReader(open(path)))
    assert list(rows[0]) == ["job", "overrides", "seed", "status", "stop_reason", "duration_s", "est_pos_mae_m",
                             "est_vel_mae_mps", "est_att_mae_deg", "ctl_pos_mae_m", "ctl_vel_mae_mps", "ctl_att_mae_deg",
                             "nees_mean", "fixes_applied", "error"]
    assert [(r["job"], r["status"], r["stop_reason"]) for r in rows] == [
        ("0", "ok", "mission_complete"), ("1", "failed", ""), ("2", "failed", ""), ("10", "ok", "tracking_lost")]
    assert [r["error"] for r in rows] == ["", "runtime.base_port: port 5600 already in use", NOT_FINISHED, ""]
    assert float(rows[0]["est_pos_mae_m"]) == 0.05 and rows[1]["est_pos_mae_m"] == "" and rows[3]["fixes_applied"] == "120"
    text = out.export_text()
    assert "job 1 failed: runtime.base_port: port 5600 already in use" in text and f"job 2 failed: {NOT_FINISHED}" in text
    assert "Traceback" not in text


def test_a_job_that_failed_after_writing_metrics_is_failed(tmp_path):
    _job(tmp_path, 0, ["seed=0"], _metrics("mission_complete", 0.05), error="OSError: [Errno 28] No space left\n")
    (row,) = job_rows(tmp_path)
    assert (row["status"], row["stop_reason"], row["error"]) == ("failed", "mission_complete",
                                                                 "OSError: [Errno 28] No space left")


@pytest.mark.parametrize("exc,line,traceback", [
    (ConfigError("runtime.base_port: port 5600 already in use"), "runtime.base_port: port 5600 already in use", False),
    (SystemExit(2), "SystemExit: exit code 2", False),  # the old job function's exit on a launch error
    (typer.Exit(2), "Exit: exit code 2", False),
    (RuntimeError("boom\nsecond line"), "RuntimeError: boom", True),
    (MemoryError(), "MemoryError", True),
])
def test_run_job_turns_any_failure_into_a_row(tmp_path, capsys, exc, line, traceback):
    (tmp_path / ERROR_FILE).write_text("stale\n")

    def fly():
        raise exc

    assert run_job(fly, tmp_path, 7) == {"status": "failed", "error": line}
    text = (tmp_path / ERROR_FILE).read_text()
    assert text.splitlines()[0] == line and ("Traceback (most recent call last)" in text) == traceback
    err = [ln for ln in capsys.readouterr().err.splitlines() if ln.strip()]
    assert err == [f"error: job 7 failed: {line}"]


def test_run_job_passes_success_and_ctrl_c(tmp_path):
    (tmp_path / ERROR_FILE).write_text("stale\n")
    assert run_job(lambda: {"stop_reason": "mission_complete"}, tmp_path, 0) == {"stop_reason": "mission_complete"}
    assert not (tmp_path / ERROR_FILE).exists()  # an earlier sweep's error is not this job's

    def interrupted():
        raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        run_job(interrupted, tmp_path, 0)


def test_a_failing_job_does_not_stop_the_sweep(cli, tmp_path):
    """runtime=sim,realtime,sim with the real-time base port held by another program: job 1 fails at launch (after
    validation: the port is only checked when its processes would start), jobs 0 and 2 fly; summary.csv has the 3
    rows and the sweep exits 1."""
    port = RealtimeRuntimeConfig().base_port
    holder = socket.socket()
    try:
        holder.bind(("127.0.0.1", port))
        holder.listen()
    except OSError:  # another program holds it already: as good
        pass
    try:
        sweep = tmp_path / "sweep"
        r = cli("fly", "-m", "perception=oracle", "+mission=hover", "mission.hover_s=0.5", "estimator=truth",
                "run.record=false", "run.print_table=false", "runtime=sim,realtime,sim", f"hydra.sweep.dir={sweep}",
                cwd=tmp_path)
    finally:
        holder.close()
    assert r.returncode == 1, r.stderr[-2000:]
    rows = list(csv.DictReader(open(sweep / "summary.csv")))
    assert [(row["job"], row["runtime"], row["status"]) for row in rows] == [
        ("0", "sim", "ok"), ("1", "realtime", "failed"), ("2", "sim", "ok")]
    assert rows[1]["error"].startswith(f"runtime.base_port: port {port}") and "already in use" in rows[1]["error"]
    for row in (rows[0], rows[2]):
        assert row["stop_reason"] == "mission_complete" and row["error"] == "" and float(row["ctl_pos_mae_m"]) < 0.01
    errors = [ln for ln in r.stderr.splitlines() if ln.startswith("error:")]
    assert errors == [f"error: job 1 failed: {rows[1]['error']}",
                      f"error: 1 of 3 jobs failed (job 1: status failed in {sweep / 'summary.csv'})"], r.stderr
    assert "Traceback" not in r.stderr and (sweep / "1" / ERROR_FILE).read_text() == rows[1]["error"] + "\n"
