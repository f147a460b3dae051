"""Replay of a recorded flight: the run's MCAP as ``Telemetry``, its timeline, and the replay controls.

The run folder is read through ``vitlctl.report.load_run`` (an unfinished log of
a killed flight is recovered, a corrupt chunk skipped and counted); the same
scene and panel code as live then draws ``telemetry.snapshot(clock.t)``.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from vitlctl.gui.camera_feed import camera_config
from vitlctl.gui.panels import path_html
from vitlctl.gui.telemetry import Telemetry
from vitlctl.gui.timeline import ReplayClock, Timeline
from vitlctl.report import RunData, load_run
from vitlctl.scene.camera import Camera

SPEEDS = ("0.25x", "0.5x", "1x", "2x", "4x", "8x")


@dataclass
class Replay:
    run: RunData
    telemetry: Telemetry
    timeline: Timeline
    camera: Camera


def load_replay(run_dir: str | Path, history_rate_hz: float = 50.0) -> Replay:
    """A run folder ready to replay; ``FileNotFoundError`` / ``ValueError`` (one line) when it cannot be."""
    run = load_run(run_dir)
    if "truth" not in run.topics or len(run.topics["truth"]["t"]) == 0:
        raise ValueError(f"{run.run_dir}: the log has no truth topic to replay")
    recorded = run.config.get("camera") or run.config.get("renderer", {}).get("camera")  # runs before the camera group
    camera = Camera.from_config(camera_config(recorded))
    tel = Telemetry.from_topics(run.topics, camera.T_BC, history_rate_hz)
    return Replay(run, tel, Timeline.of(*tel.time_arrays), camera)


def time_label(t: float, timeline: Timeline) -> str:
    return f"t = {t:.2f} s of {timeline.end_s:.2f} s"


class ReplayControls:
    """Time slider, play/pause and speed; the slider follows the clock while playing."""

    def __init__(self, gui, replay: Replay):
        tl = replay.timeline
        self.clock = ReplayClock(tl, tl.start_s)
        health = replay.run.health
        damage = (f" ({health.chunks_corrupt} corrupt chunks skipped)" if health is not None and health.chunks_corrupt
                  else "")
        gui.add_markdown(f"**replay** of {path_html(replay.run.run_dir)}"
                         + (" (recovered log)" if replay.run.recovered else "") + damage)
        self.slider = gui.add_slider("time [s]", min=tl.start_s, max=tl.end_s, step=0.05, initial_value=tl.start_s)
        self.play = gui.add_button("Play")
        self.speed = gui.add_dropdown("speed", SPEEDS, initial_value="1x")
        self.label = gui.add_markdown(time_label(tl.start_s, tl))

        @self.slider.on_update
        def _(event) -> None:
            if event.client is not None:  # a user's drag, not the clock moving the slider
                self.clock.seek(float(self.slider.value))

        @self.play.on_click
        def _(_) -> None:
            if self.clock.playing:
                self.clock.pause()
            else:
                self.clock.play()

        @self.speed.on_update
        def _(_) -> None:
            self.clock.speed = float(str(self.speed.value).rstrip("x"))

    def tick(self, wall_dt_s: float) -> float:
        """Advance the clock and mirror it in the widgets; returns the replay time."""
        t = self.clock.advance(wall_dt_s)
        # each assignment is a message to every browser (and redraws its widget): only on change
        for handle, name, value in (
            (self.slider, "value", round(t, 2)),
            (self.play, "label", "Pause" if self.clock.playing else "Play"),
            (self.label, "content", time_label(t, self.clock.timeline)),
        ):
            if getattr(handle, name) != value:
                setattr(handle, name, value)
        return t
