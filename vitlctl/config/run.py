"""What a run writes, and when it stops (the root's ``run``)."""

from __future__ import annotations

from dataclasses import dataclass

from vitlctl.config.fields import fld


@dataclass
class RunConfig:
    """What a run flies and writes."""

    pipeline: str = fld("vitl", "the flight graph: a name in pipelines/ or the path of a graph .yaml (which node runs "
                                "in which role: both runtimes read it)")
    record: bool = fld(True, "write the MCAP log of every topic")
    print_table: bool = fld(True, "print the evaluation table at the end")
    viz_rate_hz: float = fld(50.0, "rate of the Foxglove pose/transform views of truth and estimate (0: off)", unit="Hz", ge=0)
    abort_tracking_error_m: float = fld(
        3.0, "stop the flight as 'tracking_lost' when the vehicle is this far from its desired position (0: never)",
        unit="m", ge=0)
