"""The Mission tab: choose a mission config, edit its parameters, see and check the plan, fly it.

Every edit recomposes the mission (the same composition and validation as
``vitlctl fly``) and re-plans it (``planning.preview``); the plan is drawn over
the ship and checked against the flight volume and the vehicle's limits
(``planning.check_plan``).  Start flies the plan (refused with the reason when
the check fails); Land and Abort act on the running flight; Save writes the plan
as ``<viewer.missions_dir>/mission/<name>.yaml``, a folder of the user's that
Hydra searches (never the source tree's ``conf/``).  Paths are shown relative to
the working directory (or the home folder) and may wrap, so they fit the panel.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

from vitlctl.config import CONF_DIR, ConfigError
from vitlctl.gui import missions
from vitlctl.gui.panels import path_html
from vitlctl.gui.planning import PARAMS, PlanLimits, Preview, check_plan, plan_summary, preview
from vitlctl.gui.runner import FlightRunner

_STEPS = {"altitude_m": 0.1, "leg_length_m": 0.5, "speed_mps": 0.05, "hover_s": 0.5, "idle_s": 0.5}


class MissionPanel:
    """Planning and flight control widgets (in the caller's GUI container)."""

    def __init__(
        self,
        gui,
        *,
        mission_names: list[str],
        initial: str,
        base_overrides: list[str],
        limits: PlanLimits,
        runner: FlightRunner,
        on_plan: Callable[[Preview | None], None],
        start_flight: Callable[[object, str], Path] | None = None,
        conf_dir: Path = CONF_DIR,
        missions_dir: Path | str | None = None,
    ):
        self.base_overrides = list(base_overrides)
        self.limits = limits
        self.runner = runner
        self.on_plan = on_plan
        self.start_flight_fn = start_flight or runner.start
        self.conf_dir = Path(conf_dir)
        if missions_dir is None:
            from vitlctl.config.viewer import searched_missions_dir

            missions_dir = searched_missions_dir()
        self.missions_dir = Path(missions_dir).expanduser()
        self.cfg = self.typed = None
        self.refusals: list[str] = ["no plan yet"]
        self._quiet = False
        self._note = ""
        self._phase = "-"
        self._last_state = runner.state
        self.choice = gui.add_dropdown("mission", mission_names, initial_value=initial)
        self.params = {}
        for key, label, unit, lowest in PARAMS:
            self.params[key] = gui.add_number(f"{label} [{unit}]", initial_value=lowest, min=lowest, step=_STEPS[key])
        self.plan_text = gui.add_markdown("")
        with gui.add_folder("Fly"):
            self.start = gui.add_button("Start", hint="Fly the plan (simulated, paced to the wall clock)")
            self.land = gui.add_button("Land", hint="Finish the current move, hover, land there")
            self.abort = gui.add_button("Abort", color="red", hint="Stop the flight now")
            self.kill = gui.add_button("Kill motors", color="red",
                                       hint="Cut the motors now, wherever the vehicle is (latched); the flight ends")
            self.state = gui.add_markdown("mission state: **ready**")
        with gui.add_folder("Save plan", expand_by_default=False):
            self.save_name = gui.add_text(
                "name", initial_value=f"{initial}_edited", hint="Lower-case letters, digits and _; the name to fly"
            )
            self.save = gui.add_button("Save as mission config")
            self.save_text = gui.add_markdown("")
        self.choice.on_update(lambda _: self.load_mission())
        for h in self.params.values():
            h.on_update(lambda _: None if self._quiet else self.replan())
        self.start.on_click(lambda _: self.start_flight())
        self.land.on_click(lambda _: self.runner.land())
        self.abort.on_click(lambda _: self.runner.abort())
        self.kill.on_click(lambda _: self.runner.kill())
        self.save.on_click(lambda _: self.save_plan())
        self.load_mission()

    @property
    def mission(self) -> str:
        return str(self.choice.value)

    def load_mission(self) -> None:
        """Compose the chosen mission as its file says, show its parameters, re-plan."""
        try:
            _, typed = missions.compose_mission(self.mission, None, self.base_overrides)
        except ConfigError as exc:
            self._refuse([f"refused: {exc}"])
            return
        self._quiet = True
        try:
            for key, h in self.params.items():
                h.value = float(getattr(typed.mission, key))
        finally:
            self._quiet = False
        self.save_name.value = f"{self.mission}_edited"
        self.replan()

    def values(self) -> dict[str, float]:
        return {k: float(h.value) for k, h in self.params.items()}

    def replan(self) -> Preview | None:
        """Compose with the edited parameters, plan, check; draw the plan and say what is wrong with it."""
        try:
            self.cfg, self.typed = missions.compose_mission(self.mission, self.values(), self.base_overrides)
            p = preview(self.typed.mission, self.typed.vehicle.gear_height_m)
        except (ConfigError, ValueError) as exc:
            self._refuse([f"refused: {exc}"])
            return None
        self.refusals = check_plan(p, self.limits, self.typed.vehicle, self.typed.mission.altitude_m)
        head = f"**plan:** {plan_summary(p)}"
        self.plan_text.content = head + (
            "\n\n" + "\n\n".join(f"**{r}**" for r in self.refusals)
            if self.refusals
            else "\n\nwithin the flight volume and the vehicle's limits"
        )
        self.on_plan(p)
        return p

    def _refuse(self, lines: list[str]) -> None:
        self.cfg = self.typed = None
        self.refusals = lines
        self.plan_text.content = "\n\n".join(f"**{r}**" for r in lines)
        self.on_plan(None)

    def start_flight(self) -> str:
        """Fly the current plan; returns what the state line says."""
        if self.runner.running:
            return self.show_state("a flight is running: land or abort it first")
        if self.refusals or self.cfg is None:
            return self.show_state("not started: " + (self.refusals[0] if self.refusals else "no plan"))
        try:
            run_dir = self.start_flight_fn(self.cfg, self.typed.mission.name)
        except (ConfigError, RuntimeError) as exc:
            return self.show_state(f"not started: {exc}")
        self._last_state = "running"
        self.show_state("")
        return f"started: {run_dir}"

    def show_state(self, note: str = "") -> str:
        """Add a note under the state line (kept until the flight's state changes)."""
        self._note = note
        self._render_state()
        return note

    def update_state(self, phase: str) -> None:
        """Called by the GUI loop: the runner's state and the flight's phase."""
        r = self.runner
        if r.state != self._last_state:
            self._last_state = r.state
            if r.state != "running":
                self._note = ""
        self._phase = phase
        for button, disabled in ((self.start, r.running), (self.land, not r.running), (self.abort, not r.running),
                                 (self.kill, not r.running)):
            if button.disabled != disabled:  # every assignment is a message to each browser: only on change
                button.disabled = disabled
        self._render_state()

    def _render_state(self) -> None:
        r = self.runner
        if r.state == "running":
            text = f"**running** (phase: {self._phase})"
        elif r.state == "finished":
            text = f"**finished**: {r.detail}"
        elif r.state == "failed":
            text = f"**failed**: {r.detail}"
        else:
            text = "**ready**"
        if r.run_dir is not None and r.state != "idle":
            text += f"\n\nrun folder {path_html(r.run_dir)}"
        if self._note:
            text += f"\n\n{self._note}"
        content = f"mission state: {text}"
        if self.state.content != content:
            self.state.content = content

    def save_plan(self) -> str:
        name = str(self.save_name.value).strip()
        if self.cfg is None:
            msg = "not saved: there is no valid plan"
        else:
            try:
                path = missions.save_mission(name, self.cfg, self.mission, self.missions_dir, self.conf_dir)
                msg = f"saved as {path_html(path)}\n\nfly it with `vitlctl fly +mission={name}`"
                names = missions.mission_names(self.conf_dir, self.missions_dir)
                if name not in self.choice.options:
                    self.choice.options = names
            except ValueError as exc:
                msg = f"not saved: {exc}"
        self.save_text.content = msg
        return msg
