"""The GUI server: one viser server, its scene and panels, and the thread that keeps them current.

Live, the GUI thread drains the flight's ``MessageBuffer`` into ``Telemetry``
and draws its newest snapshot; replaying, it draws ``telemetry.snapshot(t)`` at
the replay clock's time.  Either way the same ``SceneView`` / ``LivePanel`` /
``PlotPanel`` / ``CameraView`` code runs, at ``viewer.update_rate_hz`` (poses,
panel) and ``viewer.plot_rate_hz`` (trails, plots).  An error while drawing is
counted and shown; it never reaches the flight, which only ever appends to the buffer.

The page: the plots docked left, the controls docked right, the 3D view between
them (nothing covers the vehicle it follows), the camera frame floating over the
view's lower left corner.
"""

from __future__ import annotations

import threading
import time
from pathlib import Path

import numpy as np

from vitlctl.config import CONF_DIR, ConfigError
from vitlctl.config.schema import VitlConfig
from vitlctl.config.viewer import LOOPBACK_HOSTS, is_loopback
from vitlctl.gui import auth
from vitlctl.gui.camera_feed import FrameFeed, downscale
from vitlctl.gui.mission_panel import MissionPanel
from vitlctl.gui.missions import mission_names
from vitlctl.gui.panels import CAMERA_SIZES_PX, NO_PLOT_LIVE, NO_PLOT_REPLAY, CameraView, LivePanel, PlotPanel
from vitlctl.gui.planning import PlanLimits, Preview
from vitlctl.gui.replay import Replay, ReplayControls
from vitlctl.gui.runner import FlightRunner
from vitlctl.gui.scene import SceneView, initial_view, splat_arrays, splat_pose
from vitlctl.gui.tap import MessageBuffer
from vitlctl.gui.telemetry import PoseView, Snapshot, Telemetry
from vitlctl.scene.camera import Camera
from vitlctl.scene.ship import build_ship

PLOTS_WIDTH_PX = 340  # the plot window, docked left


def standing(x, yaw_rad: float = 0.0) -> PoseView:
    """The vehicle at rest at ``x`` in S, level, heading ``yaw_rad`` (before a flight: where the plan starts)."""
    return PoseView(np.asarray(x, float), np.zeros(3), np.array([np.cos(yaw_rad / 2), 0.0, 0.0, np.sin(yaw_rad / 2)]))


def camera_caption(snap: Snapshot, source: str) -> str:
    """What the camera window says under its frame: when it was seen and where it came from."""
    if snap.truth is None:
        return "from the vehicle on the deck (no flight yet)"
    return f"t = {snap.t:.1f} s ({source})"


def _splats(renderer_cfg, max_n: int):
    """The splats and their pose in S when the renderer is the Gaussian one, else None."""
    if not hasattr(renderer_cfg, "ply_path"):
        return None, None
    from vitlctl.render.ply import read_ply

    if renderer_cfg.ply_path:
        model = read_ply(Path(renderer_cfg.ply_path).expanduser())
        pose = splat_pose(renderer_cfg.ply_position_in_ship_m, renderer_cfg.ply_rpy_deg, renderer_cfg.ply_scale)
    else:
        from vitlctl.render.export import ship_gaussians
        from vitlctl.scene import randomize

        model = ship_gaussians(
            min(renderer_cfg.procedural_gaussians, max_n), randomize.nominal(renderer_cfg.appearance)
        )
        pose = None
    return splat_arrays(model, max_n), pose


class GuiApp:
    """The operator's GUI for live flights (``replay=None``) or for one recorded flight.

    ``typed`` is the validated config: its ``viewer`` node sets the server and
    the plan limits; live, its renderer's camera and vehicle are the flight's
    (a replay takes the camera from the recorded run).  ``base_overrides`` are
    the command line's config overrides, kept for flights started from the GUI.
    Missions are listed from ``conf_dir`` and ``missions_dir`` (default
    ``viewer.missions_dir``), and saved into the latter.
    Every request must pass ``auth``'s checks: the operator ``token`` (``viewer.token``
    or a new one; ``None`` with ``viewer.require_token=false``, loopback only), the
    Origin and, on loopback, the Host; ``url`` carries the token.
    """

    def __init__(
        self,
        typed: VitlConfig,
        *,
        base_overrides: list[str] | tuple[str, ...] = (),
        replay: Replay | None = None,
        host: str | None = None,
        port: int | None = None,
        mission: str | None = None,
        conf_dir: Path = CONF_DIR,
        missions_dir: Path | None = None,
        runs_dir: Path | None = None,
    ):
        v = typed.viewer
        self.viewer = v
        self.limits = PlanLimits.from_config(v, typed.failsafe)  # the flight volume: the geofence less its margin
        self.replay = replay
        host = host or v.host
        if not v.require_token and not is_loopback(host):  # viewer.check() saw viewer.host, not --host
            raise ConfigError(
                f"viewer.require_token: cannot be false when the GUI binds {host}, beyond loopback "
                f"({', '.join(LOOPBACK_HOSTS)})"
            )
        self.token = (v.token or auth.new_token()) if v.require_token else None
        self.gate = auth.Gate(auth.Access(self.token, is_loopback(host)))
        self.server = auth.serve(
            self.gate, host=host, port=v.port if port is None else port, label="vitlctl", verbose=False
        )
        self.server.gui.configure_theme(control_width="large")
        self.server.gui.main_panel.dock_right()
        self.buffer = MessageBuffer(v.buffer_messages)
        self.runner = FlightRunner(self.buffer, Path(runs_dir or v.runs_dir))
        renderer_cfg = typed.renderer
        camera = replay.camera if replay is not None else Camera.from_config(typed.camera)
        self.camera = camera
        splats, pose = _splats(renderer_cfg, v.max_splats) if replay is None else (None, None)
        appearance = getattr(renderer_cfg, "appearance", None)
        self.scene = SceneView(
            self.server,
            build_ship(),
            camera,
            (np.asarray(self.limits.volume_min_m), np.asarray(self.limits.volume_max_m)),
            sea_rgb=tuple(appearance.sea_rgb) if appearance else (0.06, 0.19, 0.28),
            splats=splats,
            splat_pose=pose,
            sun_azimuth_deg=appearance.sun_azimuth_deg if appearance else 140.0,
            sun_elevation_deg=appearance.sun_elevation_deg if appearance else 50.0,
        )
        self.feed = FrameFeed(renderer_cfg, camera, v.camera_width_px) if v.camera_rate_hz > 0 else None
        self.telemetry = replay.telemetry if replay is not None else Telemetry(camera.T_BC, v.history_rate_hz)
        # Before a flight the vehicle stands where the plan starts (on its gear over the landing spot until a plan
        # is drawn); a replay starts where the log does.
        self.parked = standing([0.0, 0.0, float(typed.vehicle.gear_height_m)])
        first = None if replay is None else replay.telemetry.snapshot(replay.timeline.start_s).truth
        for key, value in initial_view(self.parked.x if first is None else first.x).items():
            setattr(self.server.initial_camera, key, value)
        self.max_rotor = float(typed.vehicle.rotor_speed_max_rad_s)
        self.errors = 0
        self.last_error = ""
        gui = self.server.gui
        self.replay_controls = None
        self.mission_panel = None
        if replay is not None:
            with gui.add_folder("Replay"):
                self.replay_controls = ReplayControls(gui, replay)
        tabs = gui.add_tab_group()
        if replay is None:
            self.missions_dir = Path(missions_dir or v.missions_dir).expanduser()
            names = mission_names(conf_dir, self.missions_dir)
            initial = mission if mission in names else ("outback" if "outback" in names else names[0])
            with tabs.add_tab("Mission"):
                self.mission_panel = MissionPanel(
                    gui,
                    mission_names=names,
                    initial=initial,
                    base_overrides=list(base_overrides),
                    limits=self.limits,
                    runner=self.runner,
                    on_plan=self._draw_plan,
                    start_flight=self.start_flight,
                    conf_dir=conf_dir,
                    missions_dir=self.missions_dir,
                )
        with tabs.add_tab("Live"):
            self.live = LivePanel(gui, self.max_rotor)
        # The plots get a window of their own (docked left): a chart in a hidden tab stops redrawing after a
        # browser resize in viser 1.1's client, and beside the scene they can be watched with any tab open.
        self.plot_window = gui.add_panel()
        with self.plot_window.add_tab("Plots"):
            self.plots = PlotPanel(gui, v.plot_window_s, NO_PLOT_LIVE if replay is None else NO_PLOT_REPLAY)
        self.plot_window.dock_left()
        self.plot_window.set_width(PLOTS_WIDTH_PX)
        self.camera_view = CameraView(gui, visible=v.camera_rate_hz > 0)
        with tabs.add_tab("View"):
            self.follow = gui.add_checkbox(
                "follow vehicle",
                bool(v.follow_vehicle),
                hint="Keep the vehicle in view: the camera moves with it (orbit and zoom stay yours)",
            )
            self.follow.on_update(lambda _: None if self.follow.value else self.scene.stop_following())
            self.layer_boxes = {}
            for layer in self.scene.layers:
                box = gui.add_checkbox(layer, self.scene.shown(layer))
                box.on_update(lambda _, name=layer, b=box: self.scene.set_layer(name, bool(b.value)))
                self.layer_boxes[layer] = box
            self.show_camera = gui.add_checkbox("camera frame", v.camera_rate_hz > 0)
            self.show_camera.on_update(lambda _: self.camera_view.set_visible(bool(self.show_camera.value)))
            self.camera_size = gui.add_dropdown(
                "camera frame size", tuple(CAMERA_SIZES_PX), initial_value=self.camera_view.size
            )
            self.camera_size.on_update(lambda _: self.camera_view.set_size(str(self.camera_size.value)))
        self.plots.choice.on_update(lambda _: setattr(self, "_slow_done", False))
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._wall = None
        self._next_slow = 0.0
        self._next_cam = 0.0
        self._drawn_t = None
        self._cam_t = None
        self._mae = None
        self._slow_done = False

    # ------------------------------------------------------------------ lifecycle

    @property
    def base_url(self) -> str:
        host = self.server.get_host()
        return f"http://{f'[{host}]' if ':' in host else host}:{self.server.get_port()}/"

    @property
    def url(self) -> str:
        """The address to open: with the operator token, as printed at start."""
        return self.base_url + (f"?{auth.TOKEN_PARAM}={self.token}" if self.token else "")

    def start(self) -> "GuiApp":
        self._thread = threading.Thread(target=self._loop, name="vitl-gui", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(5.0)
        if self.runner.started_by_gui and self.runner.running:
            self.runner.abort()
            self.runner.join(10.0)
        self.server.stop()

    def _loop(self) -> None:
        period = 1.0 / self.viewer.update_rate_hz
        while not self._stop.is_set():
            t0 = time.monotonic()
            try:
                with self._lock:
                    self.step(t0)
            except Exception as exc:  # noqa: BLE001 - a drawing bug must not stop the GUI (nor touch the flight)
                self.errors += 1
                self.last_error = f"{type(exc).__name__}: {exc}"
            self._stop.wait(max(0.0, period - (time.monotonic() - t0)))

    # ------------------------------------------------------------------ flights

    def start_flight(self, cfg, mission: str) -> Path:
        """Fly ``cfg`` from the GUI (background thread, paced); the GUI switches to it."""
        with self._lock:  # no drain between the buffer's reset and the new telemetry
            run_dir = self.runner.start(cfg, mission)
            self.new_flight()
        return run_dir

    def new_flight(self) -> None:
        """Start showing a new flight (the buffer was cleared by the runner)."""
        self.telemetry = Telemetry(self.camera.T_BC, self.viewer.history_rate_hz)
        self._drawn_t = self._cam_t = self._mae = None
        self._slow_done = False
        self.scene.reset()
        self.plots.clear()

    def attach_flight(self, control, run_dir: Path) -> None:
        """Show a flight run by the caller (``vitlctl fly ... gui=true``), with Land and Abort wired to it."""
        with self._lock:
            self.runner.attach(control, run_dir)
            self.new_flight()

    def flight_finished(self, result=None, error: str = "") -> None:
        self.runner.finish(result, error)

    def _draw_plan(self, p: Preview | None) -> None:
        self.scene.show_plan(None if p is None else p.segments(), None if p is None else p.waypoints())
        if p is not None:
            self.parked = standing(p.pos[0], p.trajectory.yaw_rad)
            self._drawn_t = self._cam_t = None  # redraw the standing vehicle and its camera's view

    # ------------------------------------------------------------------ drawing

    def buffer_note(self) -> str:
        b = self.buffer
        if self.replay is not None:
            note = f"replaying the log ({'recovered, ' if self.replay.run.recovered else ''}{self.replay.run.name})"
        else:
            note = f"{b.received} messages, {b.dropped} dropped (buffer of {b.capacity})"
        if self.errors:
            note += f"; {self.errors} drawing errors (last: {self.last_error})"
        if self.gate.refused:
            note += f"; {self.gate.refused} requests refused (last: {self.gate.last_refusal})"
        return note

    def step(self, now: float) -> float:
        """One GUI update at wall time ``now`` [s]; returns the flight time shown."""
        wall_dt = 0.0 if self._wall is None else now - self._wall
        self._wall = now
        if self.replay_controls is not None:
            t = self.replay_controls.tick(wall_dt)
        else:
            tel = self.telemetry
            for topic, msg, t_arrival in self.buffer.drain():
                tel.ingest(topic, msg, t_arrival)
            t = tel.latest_t
        tel = self.telemetry
        changed = t != self._drawn_t
        snap = tel.snapshot(t)
        parked = self.parked if self.replay is None and snap.truth is None else None
        if self.mission_panel is not None:
            self.mission_panel.update_state(snap.phase)
        if now >= self._next_slow and (changed or not self._slow_done):
            self._next_slow = now + 1.0 / self.viewer.plot_rate_hz
            self._slow_done = True
            self._mae = tel.running_mae(t)
            self.scene.update_trails(tel.trails(t, self.viewer.trail_s), tel.fixes_until(t, self.viewer.trail_s))
            self.plots.update(tel.plot(self.plots.quantity, t, self.plots.window_s))
        elif changed:
            self._slow_done = False  # the trails and plots lag this pose: redraw them when due
        if changed or self._drawn_t is None:
            self._drawn_t = t
            self.scene.update_poses(snap, parked)
            if tel.has_samples:
                self.live.update(snap, self._mae, self.buffer_note())
            else:
                self.live.waiting(self.runner.running, self.buffer_note())
        if self.follow.value:
            self.scene.follow_vehicle()
        self._update_camera(snap, parked, now)
        return t

    def _update_camera(self, snap: Snapshot, parked: PoseView | None, now: float) -> None:
        pose = snap.truth if snap.truth is not None else parked
        if not self.show_camera.value or pose is None or now < self._next_cam or snap.t == self._cam_t:
            return
        rate = self.viewer.camera_rate_hz
        if rate <= 0:
            return
        self._next_cam = now + 1.0 / rate
        self._cam_t = snap.t
        latest = self.buffer.latest_image
        if latest is not None and self.replay is None:
            image = downscale(np.asarray(latest[0].pixels), self.viewer.camera_width_px)
            source = "the flight's frame"
        elif self.feed is not None:
            image = self.feed.render(pose.x, pose.quat)
            source = "rendered by the GUI"
        else:
            return
        self.camera_view.show(image, camera_caption(snap, source))
