"""Progress of long commands: the real-time factor's format, the flight's progress line, when lines and redraws
happen (on a fake clock), a flight's log lines through the command line, and the closing lines of a flight."""

import io
import json
import re

import pytest
from rich.console import Console

from vitlctl.console import FlightProgress, ProgressLog, flight_line, real_time_factor


class FakeClock:
    def __init__(self):
        self.now = 0.0

    def __call__(self) -> float:
        return self.now


@pytest.mark.parametrize("x, text", [
    (0.3572, "0.36x"), (2.26, "2.3x"), (19.3, "19x"),  # the documented known answers
    (0.041, "0.041x"), (0.0996, "0.10x"), (0.0012, "0.0012x"), (0.996, "1.0x"), (9.96, "10x"), (123.4, "123x"),
    (1.0, "1.0x"),
    (0.0, "0x"), (float("inf"), "-"), (float("nan"), "-"),
])
def test_real_time_factor_has_two_significant_figures_and_whole_numbers_from_ten(x, text):
    assert real_time_factor(x) == text


def test_flight_line_format():
    assert flight_line(40.0, 102.0, "leg1", 180, 1.8) == "t = 40.0/102.0 s  leg1  fixes 180  1.8x real time"
    assert flight_line(3.04, 21.25, "takeoff", 12, 0.3572) == "t = 3.0/21.2 s  takeoff  fixes 12  0.36x real time"
    # an estimator without a fix count (truth, mocap), and the first tick (no factor yet): those fields left out
    assert flight_line(5.0, 102.0, "leg1", None, 19.3) == "t = 5.0/102.0 s  leg1  19x real time"
    assert flight_line(0.0, 102.0, "idle", 0, float("inf")) == "t = 0.0/102.0 s  idle  fixes 0"


def _drive(progress: FlightProgress, clock: FakeClock, ticks: int, dt_s: float, wall_per_tick_s: float,
           stop_at: int | None = None):
    """Tick a wrapped stop predicate as the simulated loop does; returns (status calls, reason)."""
    calls = [0]

    def status():
        calls[0] += 1
        return 100.0, "leg1", calls[0]

    stop = progress.watch(lambda t: "mission_complete" if stop_at is not None and t >= stop_at * dt_s else None,
                          status)
    reason = None
    for k in range(ticks):
        clock.now = k * wall_per_tick_s
        reason = stop(k * dt_s)
        if reason:
            break
    return calls[0], reason


def test_a_log_gets_one_line_per_period_of_wall_time_and_reads_the_flight_only_then():
    clock, buf = FakeClock(), io.StringIO()
    out = Console(file=buf, width=200)
    with FlightProgress("outback", out, log_every_s=10.0, clock=clock) as prog:
        # 20,000 ticks of 5 ms at 1/512 s of wall each (39 s): lines at 10, 20 and 30 s of wall
        calls, _ = _drive(prog, clock, 20000, 0.005, 1 / 512)
    lines = buf.getvalue().splitlines()
    assert len(lines) == prog.lines == 3 and calls == 3  # the flight's figures are read only for a line
    # the line at 10 s of wall is at tick 5120 (t = 25.6 s), simulated 2.56x faster than the wall clock
    assert lines[0] == "t = 25.6/100.0 s  leg1  fixes 1  2.6x real time"
    assert [float(re.match(r"t = ([\d.]+)/", x).group(1)) for x in lines] == [25.6, 51.2, 76.8]
    assert "\x1b" not in buf.getvalue()  # plain text: no cursor or colour codes in a log


def test_no_log_period_and_no_terminal_leaves_the_loop_its_own_predicate():
    def stop(t):
        return None

    prog = FlightProgress("hover", Console(file=io.StringIO()), log_every_s=0.0)
    with prog:
        assert prog.watch(stop, lambda: (1.0, "idle", 0)) is stop


def test_a_terminal_is_redrawn_at_most_four_times_a_second_and_ends_where_the_flight_stopped():
    clock, buf = FakeClock(), io.StringIO()
    out = Console(file=buf, width=200, force_terminal=True)
    with FlightProgress("outback", out, clock=clock) as prog:
        # 1/1024 s of wall a tick; the flight stops at tick 9300 (9.08 s of wall, t = 46.5 s)
        calls, reason = _drive(prog, clock, 20000, 0.005, 1 / 1024, stop_at=9300)
        task = prog.bar.tasks[0]
        assert task.completed == pytest.approx(46.5) and task.total == 100.0  # where it stopped, of the mission
    assert reason == "mission_complete"
    # a redraw on the first tick and every 0.25 s (256 ticks) after it, plus the last one where it stopped
    assert calls == 1 + 36 + 1
    assert "t = 46.5/100.0 s  leg1" in buf.getvalue()


def test_progress_log_lines_in_a_log():
    clock, buf = FakeClock(), io.StringIO()
    with ProgressLog("soak", 1.0, Console(file=buf, width=200), count=False, clock=clock) as prog:
        for k in range(30 * 128):  # a loop reporting every 1/128 s for 30 s: a line at 10, 20, 30 s
            clock.now = (k + 1) / 128
            prog.update(clock.now / 30.0, "8.50 Hz")
    assert buf.getvalue().splitlines() == ["soak 33%: 8.50 Hz", "soak 67%: 8.50 Hz", "soak 100%: 8.50 Hz"]
    buf = io.StringIO()
    with ProgressLog("bench accuracy", 20, Console(file=buf, width=200), clock=clock) as prog:
        prog.note(3, "seed 2: mission_complete")  # a unit of work done: always a line, whatever the clock
        prog.note(4, "seed 3: mission_complete")
    assert buf.getvalue().splitlines() == ["bench accuracy 3/20: seed 2: mission_complete",
                                           "bench accuracy 4/20: seed 3: mission_complete"]


def test_closing_lines_name_the_run_folder_and_the_commands_that_read_it(tmp_path, monkeypatch):
    from vitlctl.fly import closing_lines

    m = {"duration_s": 102.0, "wall_s": 286.54, "real_time_factor": 102.0 / 286.54, "stop_reason": "mission_complete"}
    run = tmp_path / "runs" / "my run"
    run.mkdir(parents=True)
    monkeypatch.chdir(tmp_path)
    assert closing_lines(m, run) == ["102.0 s simulated in 286.54 s (0.36x real time), stop: mission_complete",
                                     "run folder: runs/my run"]  # no log (run.record=false): nothing to read it
    (run / "flight.mcap").write_bytes(b"")
    lines = closing_lines(m, run)
    assert lines[2:] == ["next:",
                         "  vitlctl report 'runs/my run'        # the table and the paper's figures, from the log",
                         "  vitlctl gui --replay 'runs/my run'  # play the flight back in the browser"]
    assert closing_lines(m, run, next_commands=False) == lines[:2]  # a sweep's job: its folder only
    rt = {**m, "duration_s": 23.2, "wall_s": 30.03, "processes": {"fc": {}}}  # a real-time flight's metrics
    assert closing_lines(rt, run)[0] == ("23.2 s flown in real time (30.03 s with the start and the stop), "
                                         "stop: mission_complete")


def test_progress_is_off_with_run_progress_false_and_its_period_is_checked():
    from vitlctl.config import ConfigError, compose, validate
    from vitlctl.fly import flight_progress

    with flight_progress(compose(["+mission=hover", "run.progress=false"])) as prog:
        assert prog is None
    with flight_progress(compose(["+mission=hover", "run.progress_log_s=2.5"])) as prog:
        assert prog.period_s == 2.5 or prog.live  # in a log: lines every 2.5 s
    with pytest.raises(ConfigError, match="run.progress_log_s"):
        validate(compose(["+mission=hover", "run.progress_log_s=-1"]))


# the factor is left out while t = 0 (a first tick slower than the period: the core's compiled code loading)
LINE = re.compile(r"^t = (\d+\.\d)/(\d+\.\d) s  (\w+)  fixes (\d+)(?:  (\d+(?:\.\d+)?)x real time)?$")


def test_a_flight_in_a_log_prints_a_progress_line_every_period_and_its_next_commands(cli, tmp_path):
    """``vitlctl fly`` with its output in a pipe: plain one-line updates every ``run.progress_log_s`` of wall time,
    then the closing lines with the run folder and the commands that read it."""
    from vitlctl.console import real_time_factor as rtf_text

    run = tmp_path / "flight"
    r = cli("fly", "+mission=hover", "mission.hover_s=2", "perception=oracle", "run.progress_log_s=0.2",
            "run.print_table=false", f"hydra.run.dir={run}", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    m = json.loads((run / "metrics.json").read_text())
    out = r.stdout.splitlines()
    progress = [LINE.match(x) for x in out if x.startswith("t = ") and "/" in x.split(" s ")[0]]
    assert all(progress), out
    # a line per 0.2 s of the loop's wall time, the first after one period: never more; fewer only where one tick
    # outlasted a period (on a busy machine)
    periods = m["wall_s"] / 0.2
    assert 0.5 * periods <= len(progress) <= periods + 1, (len(progress), m["wall_s"])
    assert len(progress) >= 3
    t = [float(p.group(1)) for p in progress]
    fixes = [int(p.group(4)) for p in progress]
    assert t == sorted(t) and t[-1] <= m["duration_s"] and all(p.group(5) for p in progress if p.group(1) != "0.0")
    assert {float(p.group(2)) for p in progress} == {round(m["duration_s"], 1)}  # the mission's end, known ahead
    assert fixes == sorted(fixes) and fixes[-1] <= m["consistency"]["fixes_applied"]
    assert "\x1b" not in r.stdout
    assert out[-5:] == [
        f"{m['duration_s']:.1f} s simulated in {m['wall_s']:.2f} s ({rtf_text(m['real_time_factor'])} real time), "
        f"stop: mission_complete",
        "run folder: flight",
        "next:",
        "  vitlctl report flight        # the table and the paper's figures, from the log",
        "  vitlctl gui --replay flight  # play the flight back in the browser",
    ]


def test_bench_dkf_reports_each_timed_round_outside_what_it_times():
    """``bench dkf``'s progress: one call per timed round, counting up to the total it announces."""
    from vitlctl.estimation.bench import bench_dkf

    calls = []
    result = bench_dkf(delays_s=(0.05, 0.55), repeats=3, progress=lambda done, total, line: calls.append((done, total, line)))
    assert [c[0] for c in calls] == list(range(1, 2 * 2 * 4 + 1))  # 2 delays x 2 modes x (3 + 1 warm-up) rounds
    assert {c[1] for c in calls} == {16}
    assert calls[0][2] == "delay 0.05 s, delayed: round 0/3" and calls[-1][2] == "delay 0.55 s, naive: round 3/3"
    assert len(result["rows"]) == 4 and all(r["update_us_median"] > 0 for r in result["rows"])
