"""The web GUI's logic without a browser: planning, plan checks, saved missions, replay timeline,
the flight-to-GUI buffer, live/replay agreement, and the server's binding."""

import gzip
import json
import socket
import time
import urllib.request

import numpy as np
import pytest
from omegaconf import OmegaConf

from vitlctl.config import CONF_DIR, ConfigError, compose, load, validate
from vitlctl.config.viewer import MISSIONS_DIR_ENV, searched_missions_dir
from vitlctl.gui import missions, page
from vitlctl.gui.panels import NO_FLIGHT, path_html, shown_path
from vitlctl.gui.planning import PlanLimits, check_plan, mission_overlay, param_overrides, preview
from vitlctl.gui.scene import (
    ARM_M,
    FOLLOW_OFFSET_M,
    ROTOR_RADIUS_M,
    box_edges,
    dashed,
    following_view,
    polyline_segments,
    quad_glyph,
    ship_mesh_groups,
    splat_arrays,
)
from vitlctl.gui.tap import MessageBuffer
from vitlctl.gui.telemetry import Telemetry, decimation_keep
from vitlctl.gui.timeline import ReplayClock, Timeline, count_until, sample_index, window
from vitlctl.messages import ImuSample
from vitlctl.nodes.mission import MissionNode
from vitlctl.pipeline import run_flight
from vitlctl.records import read_topics
from vitlctl.scene.camera import Camera

EDITED = {"altitude_m": 1.2, "leg_length_m": 5.0, "speed_mps": 0.4, "hover_s": 2.0, "idle_s": 1.0}


class _Bus:
    def __init__(self):
        self.out = []

    def publish(self, topic, msg, delay_s=0.0):
        self.out.append((topic, msg))


# ---------------------------------------------------------------------------- planning


def test_preview_is_the_trajectory_the_mission_node_flies():
    _, typed = missions.compose_mission("outback", EDITED)
    gear = typed.vehicle.gear_height_m
    p = preview(typed.mission, gear, dt_s=0.05)
    # The mission node publishes the desired position every 5 ms tick; the preview samples every 10th tick.
    node = MissionNode(typed.mission, p.trajectory, 0.005, gear)
    bus = _Bus()
    ticks = np.arange(round(p.duration_s / 0.005) + 1) * 0.005
    for t in ticks:
        node.tick(float(t), bus)
    flown = np.array([m.x for topic, m in bus.out if topic == "desired"])
    on_grid = np.round(p.t / 0.005).astype(int)
    assert np.max(np.abs(flown[on_grid[:-1]] - p.pos[:-1])) < 1e-12
    # the numbers the operator typed: out 5 m aft at 1.2 m, back, down to the resting height
    assert p.pos[:, 0].min() == pytest.approx(-5.0, abs=1e-12)
    assert p.pos[:, 2].max() == pytest.approx(1.2, abs=1e-12)
    touchdown = gear - getattr(typed.mission, "land_push_m", 0.0)  # the landing may aim a little below the gear
    assert p.pos[-1] == pytest.approx([0.0, 0.0, touchdown], abs=1e-12)
    assert p.path_length_m == pytest.approx((1.2 - gear) + (1.2 - touchdown) + 2 * 5.0, rel=1e-3)
    assert p.segments().shape == (len(p.t) - 1, 2, 3)
    np.testing.assert_allclose(p.waypoints(), [[0, 0, 1.2], [-5, 0, 1.2], [0, 0, 1.2], [0, 0, touchdown]], atol=1e-12)


@pytest.mark.parametrize(
    "params,message",
    [
        ({"leg_length_m": 12.0}, "refused: leg1 reaches x = -12.00 m, outside the flight volume (x from -9 to 3 m)"),
        ({"altitude_m": 3.5}, "refused: takeoff reaches z = 3.50 m, outside the flight volume (z from 0 to 3 m)"),
        ({"speed_mps": 3.0}, "refused: leg1 flies at 3.00 m/s, faster than the limit of 1.5 m/s"),
        ({"altitude_m": 0.05}, "refused: altitude 0.05 m is not above the resting height 0.1 m"),
    ],
)
def test_invalid_plans_are_refused_with_the_reason(params, message):
    # accel_limit 3 m/s^2 lets the leg reach the asked-for speed (1 m/s^2 would cap it first)
    _, typed = missions.compose_mission("outback", params, ["mission.accel_limit_mps2=3.0"])
    p = preview(typed.mission, typed.vehicle.gear_height_m)
    errs = check_plan(p, PlanLimits.from_config(typed.viewer, typed.failsafe), typed.vehicle, typed.mission.altitude_m)
    assert message in errs, errs


def test_the_reference_mission_is_within_the_default_limits_and_tight_limits_refuse_it():
    _, typed = missions.compose_mission("outback")
    p = preview(typed.mission, typed.vehicle.gear_height_m)
    limits = PlanLimits.from_config(typed.viewer, typed.failsafe)
    assert check_plan(p, limits, typed.vehicle, typed.mission.altitude_m) == []
    tight = PlanLimits(limits.volume_min_m, limits.volume_max_m, 0.4, 0.2, 0.05, 0.3)
    errs = check_plan(p, tight, typed.vehicle, typed.mission.altitude_m)
    assert "refused: leg1 flies at 0.50 m/s, faster than the limit of 0.4 m/s" in errs
    assert any(e.startswith("refused: takeoff climbs at 0.3") for e in errs)
    assert any(e.startswith("refused: takeoff accelerates at") for e in errs)
    assert any(e.startswith("refused: takeoff needs 19.") and "more than 30% of the rotors' 50.1 N" in e for e in errs)


def test_param_overrides_name_only_known_keys():
    assert param_overrides({"altitude_m": 1.5}) == ["mission.altitude_m=1.5"]
    with pytest.raises(KeyError, match="mission parameter 'kx'"):
        param_overrides({"kx": 1.0})


def test_a_saved_mission_composes_as_an_overlay_and_plans_the_same_trajectory(tmp_path):
    cfg, typed = missions.compose_mission("outback", EDITED)
    path = missions.save_mission("gui_saved_test", cfg, "outback", tmp_path)
    text = path.read_text()
    assert path == tmp_path / "mission" / "gui_saved_test.yaml"
    assert text.startswith("# @package _global_\n# saved by vitlctl gui")
    assert "${mission.leg_length_m}" in text  # the legs keep following the parameter
    # what `vitlctl fly +mission=gui_saved_test` composes, with tmp_path on the search path
    again = validate(compose(["perception=oracle", "+mission=gui_saved_test", f"hydra.searchpath=[file://{tmp_path}]"]))
    assert again.mission.name == "gui_saved_test"
    a = preview(typed.mission, typed.vehicle.gear_height_m)
    b = preview(again.mission, again.vehicle.gear_height_m)
    assert a.trajectory.segments == b.trajectory.segments
    np.testing.assert_array_equal(a.pos, b.pos)
    # a later save of the same name replaces it; a hand-written mission is never overwritten
    missions.save_mission("gui_saved_test", cfg, "outback", tmp_path)
    (tmp_path / "mission" / "mine.yaml").write_text("# @package _global_\nmission:\n  name: mine\n")
    with pytest.raises(ValueError, match="mine.yaml: exists and was not saved by the GUI"):
        missions.save_mission("mine", cfg, "outback", tmp_path)
    with pytest.raises(ValueError, match="mission name 'Bad-Name'"):
        mission_overlay("Bad-Name", OmegaConf.to_container(cfg.mission, resolve=False), "outback")
    # a project mission's name would be shadowed by conf/ (first on the search path); the source tree is refused
    with pytest.raises(ValueError, match=r"^outback: a mission of the project \(conf/mission/outback.yaml\)"):
        missions.save_mission("outback", cfg, "outback", tmp_path)
    inside = CONF_DIR.parent / "runs" / "gui_missions_test"
    with pytest.raises(ValueError, match="viewer.missions_dir is in the vitlctl source tree: set VITLCTL_MISSIONS_DIR"):
        missions.save_mission("gui_saved_test", cfg, "outback", inside)
    assert not inside.exists()
    assert sorted(p.name for p in (tmp_path / "mission").iterdir()) == ["gui_saved_test.yaml", "mine.yaml"]


def test_missions_saved_from_the_gui_go_to_the_users_folder_that_hydra_searches(tmp_path, monkeypatch, cli):
    """Save from the Mission tab's code path: the file lands in viewer.missions_dir (never conf/), and both the
    compose API and `vitlctl fly` (its @hydra.main) find it by name."""
    from vitlctl.gui.app import GuiApp

    user = tmp_path / "missions"
    monkeypatch.setenv(MISSIONS_DIR_ENV, str(user))
    project = sorted(p.name for p in (CONF_DIR / "mission").iterdir())
    _, typed = load(["perception=oracle", "+mission=hover"])
    assert typed.viewer.missions_dir == str(user) == searched_missions_dir()
    assert f"file://{user}" in compose([], return_hydra_config=True).hydra.searchpath
    app = GuiApp(typed, port=0, mission="hover", runs_dir=tmp_path / "runs")
    try:
        panel = app.mission_panel
        for key, value in {"altitude_m": 0.8, "hover_s": 0.0, "idle_s": 0.5}.items():
            panel.params[key].value = value  # each edit re-plans, as a browser's does
        panel.save_name.value = "gui_user_hover"
        msg = panel.save_plan()
        saved = user / "mission" / "gui_user_hover.yaml"
        assert msg == f"saved as {path_html(saved)}\n\nfly it with `vitlctl fly +mission=gui_user_hover`"
        assert saved.is_file() and sorted(p.name for p in (CONF_DIR / "mission").iterdir()) == project
        assert "gui_user_hover" in panel.choice.options and "outback" in panel.choice.options
        panel.save_name.value = "hover"
        assert panel.save_plan().startswith("not saved: hover: a mission of the project")
    finally:
        app.server.stop()
    again = validate(compose(["perception=oracle", "+mission=gui_user_hover"]))
    assert (again.mission.name, again.mission.altitude_m, again.mission.hover_s) == ("gui_user_hover", 0.8, 0.0)
    r = cli("fly", "+mission=gui_user_hover", "perception=oracle", "run.record=false", "run.print_table=false",
            "run.progress=false", f"hydra.run.dir={tmp_path / 'flown'}", timeout=300)
    assert r.returncode == 0, r.stderr[-2000:]
    flown = OmegaConf.load(tmp_path / "flown" / "config.yaml")
    assert (flown.mission.name, flown.mission.altitude_m) == ("gui_user_hover", 0.8)
    assert json.loads((tmp_path / "flown" / "metrics.json").read_text())["stop_reason"] == "mission_complete"
    # the folder moves with the variable, not with the field alone (Hydra's search path could not follow it)
    with pytest.raises(ConfigError, match=rf"^viewer.missions_dir: Hydra searches {user} for saved missions, not /x"):
        load(["viewer.missions_dir=/x"])


def test_mission_names_are_the_mission_group():
    names = missions.mission_names()
    assert {"outback", "hover"} <= set(names)
    assert missions.without_mission(["+mission=outback", "estimator=truth"]) == ["estimator=truth"]


# ---------------------------------------------------------------------------- replay timeline


def test_sample_index_is_the_last_sample_seen_clamped_and_monotone():
    times = np.array([0.0, 0.5, 0.5, 1.0, 2.5])
    assert [sample_index(times, t) for t in (-1.0, 0.0, 0.49, 0.5, 0.99, 1.0, 2.4, 2.5, 99.0)] == [
        0,
        0,
        0,
        2,
        2,
        3,
        3,
        4,
        4,
    ]
    assert [count_until(times, t) for t in (-1.0, 0.0, 0.5, 3.0)] == [0, 1, 3, 5]
    assert window(times, 0.0, 1.0) == slice(1, 4)
    rng = np.random.default_rng(3)
    t = np.sort(rng.uniform(0, 100, 5000))
    queries = np.sort(rng.uniform(-10, 110, 2000))
    idx = np.array([sample_index(t, q) for q in queries])
    assert np.all(np.diff(idx) >= 0) and idx.min() == 0 and idx.max() == len(t) - 1
    inside = (queries >= t[0]) & (queries <= t[-1])
    assert np.all(t[idx[inside]] <= queries[inside]) and np.all(
        t[np.minimum(idx[inside] + 1, len(t) - 1)][idx[inside] < len(t) - 1] > queries[inside][idx[inside] < len(t) - 1]
    )
    with pytest.raises(ValueError, match="no samples"):
        sample_index(np.array([]), 1.0)


def test_replay_clock_plays_at_speed_and_stops_at_the_end():
    tl = Timeline.of(np.array([0.0, 10.0]), np.array([0.5, 20.0]))
    assert (tl.start_s, tl.end_s, tl.duration_s) == (0.0, 20.0, 20.0)
    clock = ReplayClock(tl, 0.0)
    assert clock.advance(1.0) == 0.0  # paused
    clock.play()
    clock.speed = 4.0
    assert clock.advance(0.5) == 2.0
    assert clock.advance(100.0) == 20.0 and not clock.playing
    clock.play()  # from the end: starts over
    assert clock.t == 0.0 and clock.playing
    assert clock.seek(-5.0) == 0.0 and clock.seek(25.0) == 20.0


# ---------------------------------------------------------------------------- flight -> GUI


def test_the_buffer_is_bounded_drops_oldest_and_counts():
    buf = MessageBuffer(100)
    for k in range(250):
        buf("truth", k, k * 0.005)
        buf("imu", ImuSample(k, np.zeros(3), np.zeros(3)), 0.0)  # not a GUI topic: never queued
    assert len(buf) == 100 and buf.received == 250 and buf.dropped == 150
    items = buf.drain()
    assert [m for _, m, _ in items] == list(range(150, 250))
    assert len(buf) == 0 and buf.drain() == []
    buf("image.0", "frame-a", 1.0)
    buf("image.1", "frame-b", 2.0)
    assert buf.latest_image == ("frame-b", 2.0) and len(buf) == 0


@pytest.fixture(scope="module")
def short_flight(tmp_path_factory):
    """A short hover flown with the GUI's telemetry as a live tap, and its log."""
    out = tmp_path_factory.mktemp("gui_flight")
    cfg = compose(["perception=oracle", "+mission=hover", "mission.hover_s=1", "mission.idle_s=1"])
    camera = Camera.from_config(validate(cfg).camera)
    live = Telemetry(camera.T_BC)
    result = run_flight(cfg, out, extra_taps=(live.ingest,))
    return out, result, live, Telemetry.from_topics(read_topics(out / "flight.mcap"), camera.T_BC)


def test_live_telemetry_and_replay_of_the_log_agree(short_flight):
    _, result, live, replay = short_flight
    for name in ("truth", "estimate", "desired", "command", "fix", "dkf"):
        a, b = getattr(live, name), getattr(replay, name)
        assert a.n == b.n > 0, name
        np.testing.assert_allclose(a.t, b.t, atol=1e-9)
        np.testing.assert_allclose(a.v, b.v, rtol=0, atol=1e-12)
    assert [e[1:] for e in live.events] == [e[1:] for e in replay.events]
    # 50 Hz history from the 200 Hz topics: every 4th tick, the first of each 20 ms bin
    np.testing.assert_allclose(np.diff(live.truth.t), 0.02, atol=1e-9)
    assert live.truth.t[0] == 0.0
    assert list(decimation_keep(np.arange(9) * 0.005, 50.0)) == [True, False, False, False] * 2 + [True]
    # the running MAE over the armed flight is the evaluation table's, to 50 Hz resolution
    mae = live.running_mae(1e9)
    for part in ("estimation", "control"):
        assert mae[part].position_m == pytest.approx(result.metrics[part]["position"]["mae"], rel=0.05)
    # at a replay time, fixes show by arrival (delayed), not by capture
    t = 6.0
    snap = replay.snapshot(t)
    assert snap.fixes_seen == int(np.sum(replay.fix.t <= t)) < int(np.sum(replay.fix.v[:, 0] <= t))
    assert 0.5 < snap.vision_delay_s < 0.6 and 4.5 < snap.vision_rate_hz < 5.5
    assert snap.phase == "takeoff" and snap.truth is not None and snap.estimation_error.position_m < 0.3


def test_a_replay_draws_plots_trails_and_the_camera_frame_where_the_vehicle_is(short_flight):
    from vitlctl.gui.app import GuiApp
    from vitlctl.gui.panels import NO_PLOT_REPLAY
    from vitlctl.gui.replay import load_replay

    out, *_ = short_flight
    rep = load_replay(out)
    _, typed = load(["perception=oracle"])
    app = GuiApp(typed, replay=rep, port=0)  # not started: the test steps it
    try:
        start = rep.telemetry.snapshot(rep.timeline.start_s).truth.x
        cam = app.server.initial_camera  # new browsers open on the vehicle where the log starts
        np.testing.assert_allclose(cam.look_at, start)
        np.testing.assert_allclose(cam.position - cam.look_at, FOLLOW_OFFSET_M)
        assert app.plots.note.content == NO_PLOT_REPLAY and app.plots.note.visible
        app.step(100.0)  # t = start: fewer than two samples in the window, nothing plotted yet
        assert not app.plots.has_data and app.plots.note.visible
        app.replay_controls.clock.seek(6.0)
        app.step(101.0)
        shown = [p.visible for p in app.plots.plots["position"]]
        assert shown == [True] * 3 and not app.plots.note.visible
        assert not any(p.visible for q in ("velocity", "attitude") for p in app.plots.plots[q])
        assert len(app.plots.plots["position"][2].data[0]) > 100  # z over the window, at 50 Hz
        snap = rep.telemetry.snapshot(6.0)
        np.testing.assert_allclose(app.scene.vehicle_at, snap.truth.x)
        assert app.scene.truth.visible and all(h.visible for h in app.scene.trails.values())
        trail = app.scene.trails["truth"].points
        np.testing.assert_allclose(trail[-1, 1], snap.truth.x, atol=0.02)  # the trail ends at the vehicle (50 Hz)
        assert app.camera_view.caption.content == "t = 6.0 s (rendered by the GUI)"
        assert app.feed.rendered == 2 and app.camera_view.image.image.shape == (480, 640, 3)  # at the start, at 6 s
        assert app.scene.follow_vehicle() == 0  # no browser: nothing to move
    finally:
        app.server.stop()


def test_the_gui_tap_leaves_the_flight_unchanged_even_when_it_drops(tmp_path):
    cfg = compose(["perception=oracle", "+mission=hover", "mission.hover_s=1", "mission.idle_s=1", "run.record=false"])
    plain = run_flight(cfg, tmp_path / "plain").metrics
    buf = MessageBuffer(10)  # nobody drains it: an absent browser
    tapped = run_flight(cfg, tmp_path / "tapped", extra_taps=(buf,)).metrics
    assert buf.dropped == buf.received - 10 > 1000
    for part in ("estimation", "control"):
        for q in ("position", "velocity", "attitude_deg"):
            assert tapped[part][q] == plain[part][q]


# ---------------------------------------------------------------------------- scene data


def test_ship_meshes_are_the_renderers_triangles_grouped_by_colour_and_wound_outward():
    from vitlctl.scene.ship import build_ship

    model = build_ship()
    groups = ship_mesh_groups(model)
    assert sum(len(f) for _, f, _ in groups) == len(model.tri_vertices)
    colours = {c for _, _, c in groups}
    assert len(colours) == len(groups) == len(np.unique(np.round(model.tri_colours * 255), axis=0))
    for verts, faces, _ in groups:
        tri = verts[faces]
        normal = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
        # each triangle's winding normal points like one of the model's face normals (outward)
        match = np.einsum("tk,nk->tn", normal, model.tri_normals.astype(float)).max(axis=1)
        assert np.all(match > 0)
    assert box_edges([0, 0, 0], [1, 2, 3]).shape == (12, 2, 3)
    assert polyline_segments(np.zeros((1, 3))).shape == (1, 2, 3)


def test_splats_carry_the_models_colours_and_are_subsampled():
    from vitlctl.render.ply import GaussianModel

    rng = np.random.default_rng(0)
    n = 500
    rgb = rng.uniform(0.1, 0.9, (n, 3))
    model = GaussianModel.from_rgb(
        rng.normal(size=(n, 3)),
        np.full((n, 3), 0.05),
        np.tile([1.0, 0, 0, 0], (n, 1)),
        np.full(n, 0.7),
        rgb,
        sh_degree=1,
    )
    centers, covs, rgbs, opac = splat_arrays(model, max_n=1000)
    np.testing.assert_allclose(rgbs, rgb, atol=1e-6)
    np.testing.assert_allclose(covs, np.broadcast_to(np.eye(3) * 0.05**2, (n, 3, 3)), atol=1e-7)
    assert opac.shape == (n, 1) and np.allclose(opac, 0.7)
    sub = splat_arrays(model, max_n=100)
    assert len(sub[0]) == 100 and set(map(tuple, sub[0])) <= set(map(tuple, centers))


def test_the_plan_is_dashed_in_space_so_an_out_and_back_legs_passes_share_their_dashes():
    x = np.linspace(0.0, -4.0, 161)  # 2.5 cm steps, as the preview samples a 0.5 m/s leg
    out = np.column_stack([x, np.zeros_like(x), np.ones_like(x)])
    path = np.concatenate([out, out[::-1][1:], [out[0]]])  # out, back, and a zero-length hover
    seg = polyline_segments(path)
    kept = dashed(seg, dash_m=0.25, gap_m=0.15)
    length = np.linalg.norm(kept[:, 1] - kept[:, 0], axis=1)
    assert np.all(length > 0) and length.sum() == pytest.approx(2 * 4.0 * 0.25 / 0.40, abs=0.1)
    mids = 0.5 * (kept[:, 0, 0] + kept[:, 1, 0])
    assert np.all(np.mod(mids, 0.40) < 0.25)  # both passes in the same dashes: the gaps stay open
    gap_cover = np.mod(np.linspace(-4.0, 0.0, 4001), 0.40) >= 0.25 + 0.0125  # points well inside a gap
    covered = np.zeros(4001, bool)
    for a, b in kept[:, :, 0]:
        lo, hi = min(a, b), max(a, b)
        covered |= (np.linspace(-4.0, 0.0, 4001) > lo) & (np.linspace(-4.0, 0.0, 4001) < hi)
    assert not np.any(covered & gap_cover)
    short = polyline_segments(np.array([[0.0, 0, 0], [0.05, 0, 0], [0.1, 0, 0]]) + [0.3, 0, 0])  # in a gap only
    assert len(dashed(short, 0.25, 0.15)) == 2  # kept whole rather than vanish


def test_the_vehicle_glyph_is_two_arms_and_four_rotor_rings_at_their_ends():
    glyph = quad_glyph(sides=24)
    assert glyph.shape == (2 + 4 * 24, 2, 3) and np.all(glyph[..., 2] == 0.0)
    np.testing.assert_allclose(np.abs(glyph[:2]).max(axis=(1, 2)), ARM_M)
    for k, centre in enumerate(([ARM_M, 0, 0], [-ARM_M, 0, 0], [0, ARM_M, 0], [0, -ARM_M, 0])):
        ring = glyph[2 + 24 * k : 2 + 24 * (k + 1)].reshape(-1, 3)
        np.testing.assert_allclose(np.linalg.norm(ring - centre, axis=1), ROTOR_RADIUS_M, atol=1e-12)


def test_the_follow_view_keeps_the_operators_orbit_but_not_the_browsers_half_applied_moves():
    view = np.array([-1.5, -6.0, 2.4])
    aims = [np.array([-0.08 * k, 0.0, 1.0 + 0.001 * k]) for k in range(10)]  # a leg at 0.8 m/s, aimed at at 10 Hz
    now = aims[-1]
    assert np.array_equal(following_view(view, now + view, now, aims), view)
    # a slow browser: the newest look-at point with the camera position of a frame three moves old, or the reverse
    assert np.array_equal(following_view(view, aims[-4] + view, now, aims), view)
    assert np.array_equal(following_view(view, now + view + 0.004, aims[-2], aims), view)
    orbit = np.array([4.0, -4.0, 3.0])  # the operator dragged the view round to the other quarter, and zoomed
    np.testing.assert_allclose(following_view(view, now + orbit, now, aims), orbit)
    np.testing.assert_allclose(following_view(view, now + 0.7 * view, now, aims), 0.7 * view)  # a zoom
    panned = np.array([0.5, 0.0, 0.0])  # a pan moves both: adopted as the view of the new look-at point
    np.testing.assert_allclose(following_view(view, now + view + panned, now + 2 * panned, aims), view - panned)


def test_paths_in_the_panels_are_short_and_may_wrap():
    assert shown_path("/lab/work/runs/2026-01-02/10-00-00-hover", cwd="/lab/work", home="/home/op") == (
        "runs/2026-01-02/10-00-00-hover"
    )
    assert shown_path("/home/op/.config/vitlctl/missions/mission/a.yaml", cwd="/lab", home="/home/op") == (
        "~/.config/vitlctl/missions/mission/a.yaml"
    )
    assert shown_path("/srv/runs/x", cwd="/lab", home="/home/op") == "/srv/runs/x"
    html = path_html("/home/op/.config/vitlctl/missions/mission/<a>.yaml", cwd="/lab", home="/home/op")
    assert html == "<code>~/<wbr>.config/<wbr>vitlctl/<wbr>missions/<wbr>mission/<wbr>&lt;a&gt;.yaml</code>"


def test_the_page_gets_the_label_script_once_gzip_or_not():
    from websockets.datastructures import Headers
    from websockets.http11 import Response

    doc = b"<!doctype html><html><head><title>viser</title></head><body></body></html>"
    assert page.with_label_script(doc) == doc.replace(b"</head>", page.LABEL_SCRIPT + b"</head>")
    assert page.with_label_script(page.with_label_script(doc)) == page.with_label_script(doc)
    assert page.with_label_script(b"no head here") == b"no head here"

    def served(body, **headers):
        return lambda connection, request: Response(200, "OK", Headers(**headers), body)

    wrapped = page.wrap(served(gzip.compress(doc), **{"Content-Type": "text/html; charset=utf-8",
                                                       "Content-Length": "1", "Content-Encoding": "gzip"}))
    r = wrapped(None, None)
    assert gzip.decompress(r.body) == page.with_label_script(doc)
    assert r.headers.get_all("Content-Length") == [str(len(r.body))]
    js = page.wrap(served(b"let a;", **{"Content-Type": "application/javascript", "Content-Length": "6"}))(None, None)
    assert js.body == b"let a;" and js.headers.get_all("Content-Length") == ["6"]
    assert page.wrap(lambda c, r: None)(None, None) is None  # a WebSocket upgrade


# ---------------------------------------------------------------------------- server


def test_the_gui_serves_on_a_free_port_bound_to_localhost(tmp_path):
    from vitlctl.gui.app import GuiApp

    _, typed = load(["perception=oracle", "+mission=hover"])
    assert typed.viewer.host == "127.0.0.1"
    app = GuiApp(typed, port=0, runs_dir=tmp_path).start()
    try:
        host, port = app.server.get_host(), app.server.get_port()
        assert host == "127.0.0.1" and 0 < port < 65536
        assert app.url == f"http://127.0.0.1:{port}/?token={app.token}"  # the page needs it (tests/test_gui_auth.py)
        html = urllib.request.urlopen(app.url, timeout=10).read()
        assert b"<html" in html.lower() and page.LABEL_SCRIPT in html
        # before a flight the panels say so (no made-up axis), and the vehicle stands where the plan starts
        gear = typed.vehicle.gear_height_m
        t0 = time.monotonic()
        while not app.scene.truth.visible and time.monotonic() - t0 < 10:
            time.sleep(0.05)
        np.testing.assert_allclose(app.scene.truth.position, [0.0, 0.0, gear])
        np.testing.assert_allclose(app.server.initial_camera.look_at, [0.0, 0.0, gear])
        assert app.live.text.content == NO_FLIGHT
        assert app.plots.note.visible and not any(p.visible for ps in app.plots.plots.values() for p in ps)
        with socket.socket() as s:  # bound to loopback only: the port is taken there
            assert s.connect_ex(("127.0.0.1", port)) == 0
        # the Mission tab refuses a bad plan with the reason, and Start is refused with it
        panel = app.mission_panel
        panel.params["leg_length_m"].value = 12.0
        assert "refused: leg1 reaches x = -12.00 m" in panel.plan_text.content
        assert panel.start_flight().startswith("not started: refused: leg1 reaches x = -12.00 m")
        assert app.runner.state == "idle"
    finally:
        app.stop()


def test_a_flight_started_from_the_gui_is_paced_and_writes_a_run_folder(tmp_path):
    from vitlctl.gui.runner import FlightRunner

    cfg, _ = missions.compose_mission("hover", {"hover_s": 1.0})
    buf = MessageBuffer(100000)
    runner = FlightRunner(buf, tmp_path)
    run_dir = runner.start(cfg, "hover")
    t0 = time.monotonic()
    while buf.received < 2000 and time.monotonic() - t0 < 30:
        time.sleep(0.05)
    wall = time.monotonic() - t0
    runner.abort()
    runner.join(30)
    sim_s = max(m.t for topic, m, _ in buf.drain() if topic == "truth")
    assert runner.state == "finished" and "aborted" in runner.detail
    assert sim_s < wall + 1.0  # paced: about one simulated second per wall second (unpaced it is ~50x)
    assert run_dir.parent.parent == tmp_path and run_dir.name.endswith("-hover")
    assert "pace: 1.0" in (run_dir / "config.yaml").read_text()
    assert (run_dir / "flight.mcap").is_file()


def test_gui_command_fails_with_one_line(cli, tmp_path):
    r = cli("gui", "--replay", str(tmp_path / "nope"), timeout=120)
    assert r.returncode == 2
    assert "not a run folder" in r.stderr and len(r.stderr.strip().splitlines()) == 1
    r = cli("gui", "viewer.port=70000", timeout=120)
    assert r.returncode == 2 and "viewer.port: must be <= 65535" in r.stderr
    r = cli("gui", "--host", "0.0.0.0", "--port", "0", "viewer.require_token=false", timeout=120)
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1
    assert "viewer.require_token: cannot be false when the GUI binds 0.0.0.0, beyond loopback" in r.stderr


def test_fly_gui_hook_paces_unless_the_user_set_it():
    from vitlctl.gui.cli import gui_overrides, user_set

    assert not user_set(["+mission=outback", "gui=true"], "runtime.pace")
    assert user_set(["gui=true", "runtime.pace=0"], "runtime.pace")
    assert gui_overrides(["+mission=outback", "gui=true", "runtime.pace=2", "estimator=truth"]) == ["estimator=truth"]
    _, typed = load(["gui=true", "runtime=realtime"])  # a real-time flight is watched over its ZeroMQ stream
    assert typed.gui and not hasattr(typed.runtime, "pace")
