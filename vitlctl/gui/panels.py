"""The live panel and the time-series plots (viser GUI widgets), fed from ``Snapshot`` and ``PlotData``.

``status_markdown`` is pure (the text the panel shows); ``LivePanel`` and
``PlotPanel`` own the widgets.  The plots follow the paper's figures:
position, velocity and attitude per axis with desired / estimated / true and,
for pose, the measured (vision) series, over a sliding window.
"""

from __future__ import annotations

import math

import numpy as np

from vitlctl.gui.telemetry import Errors, PlotData, Snapshot

SERIES_STYLE = {  # CSS colours as the 3D trails and the report's figures
    "desired": {"stroke": "#2ca02c", "width": 1.5},
    "estimate": {"stroke": "#d62728", "width": 1.2},
    "truth": {"stroke": "#1f77b4", "width": 1.5},
    "measured": {"stroke": "#000000", "width": 0, "points": {"show": True, "size": 3, "fill": "#000000"}},
}
QUANTITIES = ("position", "velocity", "attitude")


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
    """The status table (mission phase, vision, DKF, errors, rotors)."""

    def __init__(self, gui, max_rotor_rad_s: float):
        self.max_rotor_rad_s = float(max_rotor_rad_s)
        self.text = gui.add_markdown("waiting for the flight's first messages ...")

    def update(self, snap: Snapshot, mae: dict[str, Errors] | None, buffer_note: str) -> None:
        self.text.content = status_markdown(snap, mae, buffer_note, self.max_rotor_rad_s)


PLOT_LAYOUT = {  # quantity -> (unit, axis names, series)
    "position": ("m", ("x", "y", "z"), ("desired", "estimate", "truth", "measured")),
    "velocity": ("m/s", ("vx", "vy", "vz"), ("desired", "estimate", "truth")),
    "attitude": ("deg", ("roll", "pitch", "yaw"), ("desired", "estimate", "truth", "measured")),
}


class PlotPanel:
    """Three uplot charts (one per axis) of the chosen quantity over the sliding window.

    All nine charts are made up front (in the caller's GUI container); the
    dropdown shows one quantity's three and only those are resent.
    """

    def __init__(self, gui, window_s: float):
        self.window_s = float(window_s)
        self.choice = gui.add_dropdown("quantity", QUANTITIES, initial_value="position")
        self.choice.on_update(lambda _: self._show())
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
                    scales={"x": {"time": False}},
                    visible=q == self.quantity,
                )
                for axis in axes
            ]

    @property
    def quantity(self) -> str:
        return str(self.choice.value)

    def _show(self) -> None:
        for q, plots in self.plots.items():
            for p in plots:
                p.visible = q == self.quantity

    def update(self, data: PlotData | None) -> None:
        if data is None or data.quantity not in self.plots:
            return
        names = PLOT_LAYOUT[data.quantity][2]
        for p, s in zip(self.plots[data.quantity], data.series):
            p.data = (np.asarray(data.t, np.float64), *(np.asarray(s[k], np.float64) for k in names))
