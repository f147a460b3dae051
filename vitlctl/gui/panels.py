"""The live panel, the time-series plots and the camera frame (viser GUI widgets), fed from ``Snapshot``,
``PlotData`` and the frames.

``status_markdown``, ``shown_path`` and ``path_html`` are pure (the text the
panels show); ``LivePanel``, ``PlotPanel`` and ``CameraView`` own the widgets.
The plots follow the paper's figures: position, velocity and attitude per axis
with desired / estimated / true and, for pose, the measured (vision) series,
over a sliding window; until there is something to plot they say so instead of
drawing an empty axis.
"""

from __future__ import annotations

import html
import math
import os
from pathlib import Path

import numpy as np

from vitlctl.gui.telemetry import Errors, PlotData, Snapshot

SERIES_STYLE = {  # CSS colours as the 3D trails and the report's figures
    "desired": {"stroke": "#2ca02c", "width": 1.5},
    "estimate": {"stroke": "#d62728", "width": 1.2},
    "truth": {"stroke": "#1f77b4", "width": 1.5},
    "measured": {"stroke": "#000000", "width": 0, "points": {"show": True, "size": 3, "fill": "#000000"}},
}
QUANTITIES = ("position", "velocity", "attitude")


NO_FLIGHT = "**no flight yet**: plan one in the Mission tab and press Start"
WAITING = "waiting for the flight's first messages ..."


def shown_path(path: str | Path, cwd: str | Path | None = None, home: str | Path | None = None) -> str:
    """``path`` as a panel shows it: relative to the working directory inside it, ``~/...`` under the home
    folder, else absolute."""
    p = Path(os.path.abspath(Path(path).expanduser()))
    cwd = Path(os.path.abspath(cwd if cwd is not None else os.getcwd()))
    home = Path(os.path.abspath(home if home is not None else Path.home()))
    if p.is_relative_to(cwd):
        return str(p.relative_to(cwd)) if p != cwd else "."
    if p.is_relative_to(home):
        return "~/" + str(p.relative_to(home)) if p != home else "~"
    return str(p)


def path_html(path: str | Path, cwd: str | Path | None = None, home: str | Path | None = None) -> str:
    """``shown_path`` as inline code (in a panel's markdown) that may wrap after each ``/``, so a long path
    fits the panel's width instead of widening it."""
    return "<code>" + html.escape(shown_path(path, cwd, home)).replace("/", "/<wbr>") + "</code>"


def _num(v: float, fmt: str) -> str:
    return "-" if v is None or not math.isfinite(v) else format(v, fmt)


def _errors(e: Errors | None) -> str:
    if e is None:
        return "-"
    return f"{e.position_m:.3f} m, {e.velocity_mps:.3f} m/s, {e.attitude_deg:.2f} deg"


def status_markdown(snap: Snapshot, mae: dict[str, Errors] | None, buffer_note: str, max_rotor_rad_s: float) -> str:
    """The live panel's table for one snapshot."""
    rotors = "-"
    if snap.rotor_cmd_rad_s is not None:
        w = snap.rotor_cmd_rad_s
        rotors = (
            " ".join(f"{v:.0f}" for v in w) + f" rad/s ({100 * np.max(w) / max_rotor_rad_s:.0f} % max), "
            f"thrust {snap.thrust_n:.1f} N, {'armed' if snap.armed else 'disarmed'}"
        )
    dkf = (
        f"NIS {_num(snap.nis_last, '.2f')} (mean {_num(snap.nis_mean, '.1f')} over 5 s; 6 expected), "
        f"{snap.fixes_applied} applied, {snap.fixes_rejected} rejected"
    )
    if snap.last_rejection:
        dkf += f" (last: {snap.last_rejection})"
    rows = [
        ("mission phase", f"**{snap.phase}**"),
        ("failsafe", snap.failsafe if snap.failsafe == "watching" else f"**{snap.failsafe}**"),
        ("time", f"{snap.t:.2f} s"),
        (
            "vision",
            f"{_num(snap.vision_rate_hz, '.2f')} Hz, delay {_num(snap.vision_delay_s, '.3f')} s, {snap.fixes_seen} fixes",
        ),
        ("DKF", dkf),
        ("estimation error", _errors(snap.estimation_error)),
        ("control error", _errors(snap.control_error)),
        ("MAE so far (est.)", _errors(mae["estimation"]) if mae else "-"),
        ("MAE so far (ctrl.)", _errors(mae["control"]) if mae else "-"),
        ("rotor commands", rotors),
        ("GUI stream", buffer_note),
    ]
    lines = ["| | |", "|---|---|", *[f"| {k} | {v} |" for k, v in rows]]
    if snap.events:
        lines.append("")
        lines.append("events: " + "; ".join(f"{t:.1f} s {kind} {detail}" for t, kind, detail in snap.events[-3:]))
    return "\n".join(lines)


class LivePanel:
    """The status table (mission phase, vision, DKF, errors, rotors); before the flight's first message, what to do."""

    def __init__(self, gui, max_rotor_rad_s: float):
        self.max_rotor_rad_s = float(max_rotor_rad_s)
        self.text = gui.add_markdown(NO_FLIGHT)

    def update(self, snap: Snapshot, mae: dict[str, Errors] | None, buffer_note: str) -> None:
        self._set(status_markdown(snap, mae, buffer_note, self.max_rotor_rad_s))

    def waiting(self, flying: bool, buffer_note: str) -> None:
        """No message yet: 'no flight yet', or (a flight started) 'waiting for its first messages'."""
        self._set(f"{WAITING}\n\nGUI stream: {buffer_note}" if flying else NO_FLIGHT)

    def _set(self, content: str) -> None:
        if self.text.content != content:  # each assignment is a message to every browser
            self.text.content = content


PLOT_LAYOUT = {  # quantity -> (unit, axis names, series)
    "position": ("m", ("x", "y", "z"), ("desired", "estimate", "truth", "measured")),
    "velocity": ("m/s", ("vx", "vy", "vz"), ("desired", "estimate", "truth")),
    "attitude": ("deg", ("roll", "pitch", "yaw"), ("desired", "estimate", "truth", "measured")),
}


PLOT_PADDING_PX = (12, 12, 0, 0)  # top, right, bottom, left: room for the top tick's label (viser's 0 clips it)
NO_PLOT_LIVE = "**no flight yet**: the plots start with the flight's first messages"
NO_PLOT_REPLAY = "**nothing to plot yet** at this time of the log: press Play or move the time slider"


class PlotPanel:
    """Three uplot charts (one per axis) of the chosen quantity over the sliding window.

    All nine charts are made up front (in the caller's GUI container); the
    dropdown shows one quantity's three and only those are resent.  Until the
    first data arrive (and after ``clear``) the charts are hidden and a note
    says why: an empty chart would show a made-up axis.
    """

    def __init__(self, gui, window_s: float, empty_note: str = NO_PLOT_LIVE):
        self.window_s = float(window_s)
        self.has_data = False
        self.choice = gui.add_dropdown("quantity", QUANTITIES, initial_value="position")
        self.choice.on_update(lambda _: self._show())
        self.note = gui.add_markdown(empty_note)
        self.plots: dict[str, list] = {}
        for q, (unit, axes, names) in PLOT_LAYOUT.items():
            series = ({"label": "t [s]"}, *({"label": k, **SERIES_STYLE[k]} for k in names))
            empty = tuple(np.zeros(2) if i else np.array([0.0, 1.0]) for i in range(len(series)))
            self.plots[q] = [
                gui.add_uplot(
                    empty,
                    series,
                    title=f"{q} {axis} [{unit}]",
                    aspect=2.2,
                    padding=PLOT_PADDING_PX,
                    legend={"live": False},  # the names only: live values wrap the legend in a narrow window
                    scales={"x": {"time": False}},
                    visible=False,
                )
                for axis in axes
            ]

    @property
    def quantity(self) -> str:
        return str(self.choice.value)

    def _show(self) -> None:
        for q, plots in self.plots.items():
            for p in plots:
                visible = self.has_data and q == self.quantity
                if p.visible != visible:
                    p.visible = visible
        self.note.visible = not self.has_data

    def clear(self) -> None:
        """Back to the note (a new flight starts)."""
        self.has_data = False
        self._show()

    def update(self, data: PlotData | None) -> None:
        """Show ``data`` (None: keep what is shown)."""
        if data is None or data.quantity not in self.plots:
            return
        if not self.has_data:
            self.has_data = True
            self._show()
        names = PLOT_LAYOUT[data.quantity][2]
        for p, s in zip(self.plots[data.quantity], data.series):
            p.data = (np.asarray(data.t, np.float64), *(np.asarray(s[k], np.float64) for k in names))


CAMERA_SIZES_PX = {"small": 300, "large": 600}  # width of the camera window
NO_FRAME = "no camera frame yet"


class CameraView:
    """The latest camera frame in a window of its own, floating over the 3D view's lower left corner.

    ``size`` is 'small' or 'large' (the View tab); hovering the image shows viser's expand button, which opens it
    at full size.  The caption says when the frame was taken and where it came from.
    """

    def __init__(self, gui, size: str = "small", visible: bool = True):
        self.window = gui.add_panel(visible=visible)
        with self.window.add_tab("Camera"):
            self.image = gui.add_image(np.full((48, 64, 3), 40, np.uint8), format="jpeg", jpeg_quality=85)
            self.caption = gui.add_markdown(NO_FRAME)
        self.size = size
        self.window.float(x=12, y=-12, width=CAMERA_SIZES_PX[size])

    def set_size(self, size: str) -> None:
        if size not in CAMERA_SIZES_PX:
            raise ValueError(f"camera frame size {size!r}: one of {', '.join(CAMERA_SIZES_PX)}")
        self.size = size
        self.window.float(x=12, y=-12, width=CAMERA_SIZES_PX[size])

    def set_visible(self, visible: bool) -> None:
        if self.window.visible != visible:
            self.window.visible = visible

    def show(self, image: np.ndarray, caption: str) -> None:
        self.image.image = image
        if self.caption.content != caption:
            self.caption.content = caption
