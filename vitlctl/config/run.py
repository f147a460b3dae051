"""What a run writes, and when it stops (the root's ``run``)."""

from __future__ import annotations

from dataclasses import dataclass

from vitlctl.config.fields import fld


@dataclass
class RunConfig:
    """What a run flies and writes."""

    pipeline: str = fld("", "the flight graph: a name in pipelines/ or the path of a graph .yaml (which node runs "
                            "in which role: both runtimes read it); empty: the hardware option's (vitl for "
                            "hardware=mock, vitl_lab for hardware=lab)")
    record: bool = fld(True, "write the MCAP log of every topic")
    log_fsync_s: float = fld(2.0, "push the log to the disk this often (finish its open chunk, fsync), so a power cut "
                                  "loses at most this much of it (0: only when the log is closed)", unit="s", ge=0)
    print_table: bool = fld(True, "print the evaluation table at the end")
    progress: bool = fld(True, "show a simulated flight's progress (time, phase, fixes, real-time factor): live on a "
                               "terminal, a line every run.progress_log_s where the output is not one (false: none)")
    progress_log_s: float = fld(10.0, "where the output is not a terminal (a log, a pipe): one progress line this "
                                      "often, of wall time (0: none)", unit="s", ge=0)
    viz_rate_hz: float = fld(50.0, "rate of the Foxglove pose/transform views of truth and estimate (0: off)", unit="Hz", ge=0)
    preflight: bool = fld(False, "a real-time flight checks every device of this machine first (vitlctl hw check, "
                                 "run.preflight_s each) and starts nothing, so nothing can arm, unless all pass; "
                                 "the lines go to metrics.json (preflight)")
    preflight_s: float = fld(1.0, "how long the preflight check measures each device", unit="s", gt=0, le=60)
    abort_tracking_error_m: float = fld(
        3.0, "stop the flight as 'tracking_lost' when the vehicle is this far from its desired position (0: never)",
        unit="m", ge=0)
