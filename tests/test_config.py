"""Every option of every group composes and builds; bad configs fail with one line naming the key."""

import json
from pathlib import Path

import pytest
from hydra.core.config_store import ConfigStore

from vitlctl.config import CONF_DIR, ConfigError, compose, ensure_registered, expand_sweep, load, validate
from vitlctl.pipeline import build_flight


def group_options():
    ensure_registered()
    opts = []
    for group_dir in sorted(p for p in CONF_DIR.iterdir() if p.is_dir() and p.name != "hydra"):
        for f in sorted(group_dir.glob("*.yaml")):
            opts.append((group_dir.name, f.stem))
    repo = ConfigStore.instance().repo
    for group in ("hardware",):  # plugin-provided options live in the ConfigStore
        for name in sorted(repo.get(group, {})):
            opts.append((group, name.removesuffix(".yaml")))
    return opts


@pytest.mark.parametrize("group,option", [o for o in group_options() if o != ("hardware", "lab")])
def test_every_option_composes_and_builds(group, option):
    override = f"+mission={option}" if group == "mission" else f"{group}={option}"
    typed = validate(compose([override]))
    flight = build_flight(typed)
    names = [n.name for n in flight.nodes]
    assert names == ["plant", "imu", "vicon", "perception", "mission", "estimator", "failsafe", "controller", "safety",
                     "recorder"]
    assert flight.trajectory.duration_s > 0


def test_the_lab_hardware_composes_into_its_own_graph():
    """``hardware=lab`` validates once the capture server's address is set (no default address exists) and builds
    the lab's graph (pipelines/vitl_lab.yaml), where the devices stand in for the simulated plant."""
    with pytest.raises(ConfigError, match="^hardware.mocap.hostname: type vicon needs the address of its capture "):
        validate(compose(["hardware=lab"]))
    typed = validate(compose(["hardware=lab", "hardware.mocap.hostname=192.0.2.10"]))  # TEST-NET-1, never routed
    assert typed.hardware.imu.rate_hz == 200.0 and typed.hardware.mocap.rigid_body == "vitl"
    assert [n.name for n in build_flight(typed).nodes] == ["vicon", "plant", "imu", "perception", "mission", "estimator",
                                                           "failsafe", "controller", "motors", "safety", "recorder"]


@pytest.mark.parametrize(
    "override,message",
    [
        ("vehicle.mass_kg=-1", "vehicle.mass_kg: must be > 0, got -1.0"),
        ("controller.foo=1", "controller.foo: Key 'foo' not in 'GeometricControllerConfig'"),
        ("controller.rate_hz=0", "controller.rate_hz: must be > 0, got 0.0"),
        ("hardware.imu.rate_hz=0", "hardware.imu.rate_hz: must be > 0, got 0.0"),
        ("controller.kx=[1,2]", "controller.kx: needs 3 values, got 2"),
        ("vehicle.frame=hex", "vehicle.frame: must be one of plus, x; got 'hex'"),
        ("vehicle.thrust_coeff=1e-7", "vehicle.thrust_coeff: the rotors cannot lift the vehicle"),
        ("mission.altitude_m=nan", "mission.altitude_m: must be finite, got nan"),
    ],
)
def test_bad_values_fail_with_the_key(override, message):
    with pytest.raises(ConfigError) as info:
        load([override])
    assert message in str(info.value)
    assert "\n" not in str(info.value)


def test_wrong_type_fails_at_composition():
    with pytest.raises(Exception) as info:
        compose(["vehicle.mass_kg=heavy"])
    from vitlctl.config import explain

    assert explain(info.value).startswith("vehicle.mass_kg:")


def test_expand_sweep_is_the_cartesian_product():
    jobs = expand_sweep(["+mission=hover", "estimator=truth,mocap", "seed=1,2,3"])
    assert len(jobs) == 6
    assert ["+mission=hover", "estimator=mocap", "seed=3"] in jobs


@pytest.mark.parametrize(
    "args,needle",
    [
        (["config", "vehicle.mass_kg=-1"], "vehicle.mass_kg: must be > 0"),
        (["config", "estimator=nope"], "options in 'estimator': dkf, mocap, truth"),
        (["config", "runtime.dt_s=0.003"], "hardware.imu.rate_hz: 200.0 Hz is not a whole number of runtime ticks"),
        (["fly", "+mission=hover", "controller.kx=[1,2]"], "controller.kx: needs 3 values"),
        (["fly", "-m", "+mission=hover", "vehicle.mass_kg=1,-2"], "vehicle.mass_kg: must be > 0, got -2.0"),
        # the filter's history must hold the latest fix the timing can produce (0.55 s +- jitter here)
        (["fly", "+mission=outback", "estimator.tau_max_s=0.5"],
         "estimator.tau_max_s: 0.5 s is shorter than the longest fix delay this configuration can produce (0.595 s"),
        (["config", "perception=oracle", "perception.inference_jitter_s=0.05"], "set it to at least 0.76"),
    ],
)
def test_cli_bad_config_is_one_line_and_exit_2(cli, tmp_path, args, needle):
    r = cli(*args, cwd=tmp_path)
    assert r.returncode == 2, r.stderr
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and needle in lines[0], r.stderr
    assert "Traceback" not in r.stderr
    assert not (tmp_path / "runs").exists()  # nothing launched


def test_cli_config_prints_the_composition(cli, tmp_path):
    r = cli("config", "+mission=outback", "controller.kx=[1,2,3]", "--resolve", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    assert "name: outback" in r.stdout and "- 1.0\n  - 2.0\n  - 3.0" in r.stdout
    assert "length_m: 7.5" in r.stdout


def test_two_run_multirun_sweep(cli, tmp_path):
    r = cli(
        "fly", "-m", "perception=oracle", "+mission=hover", "mission.hover_s=0.5", "estimator=truth,mocap",
        "run.print_table=false",
        f"hydra.sweep.dir={tmp_path}/sweep", "hydra/launcher=joblib", cwd=tmp_path,
    )
    assert r.returncode == 0, r.stderr[-2000:]
    runs = sorted(Path(tmp_path, "sweep").glob("*/metrics.json"))
    assert len(runs) == 2
    for path in runs:
        m = json.loads(path.read_text())
        assert m["stop_reason"] == "mission_complete"
        assert m["control"]["position"]["mae"] < 0.02
    overrides = [Path(p.parent, ".hydra", "overrides.yaml").read_text() for p in runs]
    assert any("estimator=truth" in o for o in overrides) and any("estimator=mocap" in o for o in overrides)


# --------------------------------------------------------------------------- documented limits

FLIGHT = "MAX_FLIGHT_S, 4 h: a simulated flight keeps ~5 GB an hour"


@pytest.mark.parametrize(
    "overrides,message",
    [
        (["+mission=hover", "mission.hover_s=1e8"], f"mission.hover_s: must be <= 14400 ({FLIGHT}), got 1e+08"),
        (["+mission=hover", "mission.settle_s=20000"], f"mission.settle_s: must be <= 14400 ({FLIGHT}), got 20000.0"),
        (["runtime.max_duration_s=1e12"], f"runtime.max_duration_s: must be <= 14400 ({FLIGHT}), got 1e+12"),
        # each part under the cap, the whole over it: three 5000 s hovers (outback's legs hover mission.hover_s)
        (["+mission=outback", "mission.hover_s=5000"],
         f"mission.hover_s: the mission takes at least 15040 s (the hover after take-off: 5000 s), more than the "
         f"14400 s a flight may last ({FLIGHT})"),
        (["+mission=outback", "mission.speed_mps=1e-9"],
         f"mission.legs[0]: the mission takes at least 1.5e+10 s (leg 1, 7.5 m at 1e-09 m/s: 7.5e+09 s), more than "
         f"the 14400 s a flight may last ({FLIGHT})"),
        (["+mission=outback", "mission.accel_limit_mps2=1e-12"],
         f"mission.accel_limit_mps2: the mission takes at least 1.47492e+07 s (leg 1, 7.5 m at 1e-12 m/s^2: "
         f"5.47723e+06 s), more than the 14400 s a flight may last ({FLIGHT})"),
        (["+mission=hover", "mission.climb_speed_mps=1e-6"],
         f"mission.climb_speed_mps: the mission takes at least 1.80001e+06 s (take-off and landing, 0.9 m at 1e-06 "
         f"m/s each: 1.8e+06 s), more than the 14400 s a flight may last ({FLIGHT})"),
        (["scheduling.instances=100000"], "scheduling.instances: must be <= 16 (MAX_INSTANCES: each instance is a "
                                          "process with its own network and port; the paper runs 1-4), got 100000"),
        (["scheduling.rate_hz=1e9"], "scheduling.rate_hz: must be <= 100.0 (no renderer here draws faster; the paper's "
                                     "fixes come at 5-11 Hz), got 1e+09"),
        (["estimator.tau_max_s=1e8"], "estimator.tau_max_s: must be <= 10.0 (the buffer holds tau_max_s of 200 Hz "
                                      "states, covariances and IMU samples; the paper uses 0.55 s and 5.5 s), "
                                      "got 1e+08"),
        (["camera.width_px=100000"], "camera.width_px: must be <= 4096 (MAX_IMAGE_PX: a 4096 x 4096 float frame is "
                                     "200 MB; the network sees 640 x 480), got 100000"),
        (["renderer=gaussian", "renderer.procedural_gaussians=1000000000"],
         "renderer.procedural_gaussians: must be <= 10000000 (MAX_GAUSSIANS: a trained ship is 0.2-3 M Gaussians, "
         "10 M a 2.5 GB .ply and ~9.5 GB while it loads), got 1000000000"),
        (["scheduling.instances=0"], "scheduling.instances: must be >= 1, got 0"),  # a minimum carries no reason
    ],
)
def test_limits_fail_with_the_key_and_the_limit(overrides, message):
    with pytest.raises(ConfigError) as info:
        load(overrides)
    assert str(info.value) == message


def test_limits_admit_their_maximum():
    _, typed = load(["scheduling.instances=16", "scheduling.rate_hz=100", "estimator.tau_max_s=10",
                     "camera.width_px=4096", "camera.height_px=4096", "runtime.max_duration_s=14400"])
    assert typed.scheduling.instances == 16 and typed.runtime.max_duration_s == 14400
    # 14000 s of hover and the rest of the hover mission (3 s idle, 1 s settle, take-off and landing) fit in 4 h
    _, typed = load(["+mission=hover", "mission.hover_s=14000", "runtime.max_duration_s=14400"])
    parts = typed.mission.least_duration_s(typed.vehicle.gear_height_m)
    assert 14004 < sum(p[0] for p in parts) < 14400


def test_the_least_duration_never_exceeds_the_planned_one():
    """The refusal is safe: the config-only lower bound is at most the planner's duration (plus the settle)."""
    from hypothesis import given, settings
    from hypothesis import strategies as st

    from vitlctl.config.mission import LegConfig, MissionConfig
    from vitlctl.nodes.mission import plan

    pos = st.floats(1e-3, 1e3)

    @settings(max_examples=60, deadline=None)
    @given(altitude=st.floats(0.2, 50), climb=pos, accel=pos, idle=st.floats(0, 100), hover=st.floats(0, 100),
           legs=st.lists(st.tuples(st.floats(0, 500), pos, st.floats(0, 100)), max_size=4))
    def check(altitude, climb, accel, idle, hover, legs):
        m = MissionConfig(altitude_m=altitude, climb_speed_mps=climb, accel_limit_mps2=accel, idle_s=idle,
                          hover_s=hover, legs=[LegConfig(length_m=d, speed_mps=v, hover_s=h) for d, v, h in legs])
        least = sum(p[0] for p in m.least_duration_s(0.1))
        assert least <= plan(m, 0.1).duration_s + m.settle_s + 1e-9

    check()
    _, typed = load(["+mission=outback"])
    least = sum(p[0] for p in typed.mission.least_duration_s(typed.vehicle.gear_height_m))
    planned = plan(typed.mission, typed.vehicle.gear_height_m).duration_s + typed.mission.settle_s
    assert 0.4 * planned < least <= planned  # and not a vacuous bound on the reference mission (49 s of 102 s)


def test_cli_refuses_a_flight_too_long_at_start_not_with_a_memory_error(cli, tmp_path):
    r = cli("fly", "+mission=hover", "mission.hover_s=1e8", cwd=tmp_path)
    assert r.returncode == 2, r.stderr[-2000:]
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert lines == [f"error: mission.hover_s: must be <= 14400 ({FLIGHT}), got 1e+08"], r.stderr
    assert not (tmp_path / "runs").exists()
