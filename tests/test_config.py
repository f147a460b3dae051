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


@pytest.mark.parametrize("group,option", group_options())
def test_every_option_composes_and_builds(group, option):
    override = f"+mission={option}" if group == "mission" else f"{group}={option}"
    typed = validate(compose([override]))
    flight = build_flight(typed)
    names = [n.name for n in flight.nodes]
    assert names == ["plant", "imu", "vicon", "perception", "mission", "estimator", "failsafe", "controller", "safety",
                     "recorder"]
    assert flight.trajectory.duration_s > 0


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
