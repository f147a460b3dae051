"""Ground and onboard on two machines: two network namespaces joined by a veth pair (addresses from the
benchmarking range 198.18.0.0/15, which exist only inside them), the onboard machine's clock 0.3 s off the
ground's, CURVE keys, the emulated WiFi link's delay and jitter.  The flight completes, the clock offset is
measured to well under a millisecond, and the fixes' delays and the accuracy are the single-machine flight's."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest
from conftest import REPO, free_base_port

from vitlctl.config import compose

GROUND, ONBOARD = "198.18.0.1", "198.18.0.2"
SKEW_S = 0.3  # the onboard machine's clock runs this far ahead of the ground's
# a short hover (the flight's figures are compared, not judged against the paper); slack in each inference slot
COMMON = ["perception=oracle", "+mission=hover", "mission.hover_s=3", "mission.idle_s=2", "mission.climb_speed_mps=0.6",
          "perception.inference_s=0.2", "runtime=realtime", "run.print_table=false"]


def _ip(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(["ip", *args], capture_output=True, text=True)


@pytest.fixture
def two_machines():
    """Namespaces ``vitl-g-<pid>`` (ground, 198.18.0.1) and ``vitl-o-<pid>`` (onboard, 198.18.0.2) joined by a veth
    pair; removed afterwards (with the pair).  Skipped, with the reason, where namespaces cannot be made."""
    tag = os.getpid() % 100000
    g, o = f"vitl-g-{tag}", f"vitl-o-{tag}"
    steps = [("netns", "add", g), ("netns", "add", o),
             ("link", "add", f"vg{tag}", "netns", g, "type", "veth", "peer", "name", f"vo{tag}", "netns", o),
             ("-n", g, "addr", "add", f"{GROUND}/30", "dev", f"vg{tag}"),
             ("-n", o, "addr", "add", f"{ONBOARD}/30", "dev", f"vo{tag}"),
             ("-n", g, "link", "set", f"vg{tag}", "up"), ("-n", o, "link", "set", f"vo{tag}", "up"),
             ("-n", g, "link", "set", "lo", "up"), ("-n", o, "link", "set", "lo", "up")]
    try:
        for step in steps:
            r = _ip(*step)
            if r.returncode != 0:
                pytest.skip(f"cannot make the two network namespaces (ip {' '.join(step)}: {r.stderr.strip()})")
        yield g, o
    finally:
        _ip("netns", "del", g)
        _ip("netns", "del", o)


def _fly(ns: str, args: list[str]) -> subprocess.Popen:
    env = dict(os.environ, PYTHONWARNINGS="ignore", VITLCTL_TEST_MARK="two-machines")
    return subprocess.Popen(["ip", "netns", "exec", ns, sys.executable, "-m", "vitlctl.cli", "fly", *args], cwd=REPO,
                            env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)


def test_a_flight_on_two_machines_with_their_clocks_apart_flies_as_on_one(two_machines, tmp_path):
    from test_realtime import vitlctl_children

    from vitlctl.pipeline import run_flight

    g, o = two_machines
    keys = tmp_path / "keys"
    r = subprocess.run([sys.executable, "-m", "vitlctl.cli", "keys", "generate", str(keys)], cwd=REPO,
                       capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    base = free_base_port() + 1
    net = [f"runtime.base_port={base}", f"runtime.ground_host={GROUND}", f"runtime.onboard_host={ONBOARD}",
           f"runtime.curve.keys_dir={keys}"]
    ground = _fly(g, [*COMMON, *net, "runtime.roles=[ground]", f"hydra.run.dir={tmp_path / 'ground'}"])
    onboard = _fly(o, [*COMMON, *net, "runtime.roles=[onboard]", f"runtime.clock_skew_s={SKEW_S}",
                       f"hydra.run.dir={tmp_path / 'onboard'}"])
    try:
        out_o, _ = onboard.communicate(timeout=180)
        if onboard.returncode != 0:  # the ground would wait for the vehicle's processes
            ground.kill()
        out_g, _ = ground.communicate(timeout=60)
    finally:
        for p in (ground, onboard):
            if p.poll() is None:
                p.kill()
    assert onboard.returncode == 0, out_o[-3000:]
    assert ground.returncode == 0, out_g[-3000:]
    gm = json.loads((tmp_path / "ground" / "metrics.json").read_text())
    om = json.loads((tmp_path / "onboard" / "metrics.json").read_text())
    assert gm["stop_reason"] == om["stop_reason"] == "mission_complete", (gm["stop_reason"], om["stop_reason"])
    assert set(gm["processes"]) == {"plant", "ground", "instance-0", "instance-1", "fc", "recorder"}
    # the offset (ground less onboard) measured over the link, and its track in the onboard run folder
    clock = om["clock"]
    assert clock["converged"] and abs(clock["offset_s"] + SKEW_S) < 1e-3 and clock["uncertainty_s"] < 2e-3, clock
    track = (tmp_path / "onboard" / "clock.csv").read_text().splitlines()
    assert track[0].startswith("t_s,offset_s") and len(track) > 10
    assert all(abs(float(line.split(",")[1]) + SKEW_S) < 2e-3 for line in track[1:])
    watch = clock["watch"]  # watched all flight against the offset the processes fly on: no drift, never silent
    assert watch["max_drift_s"] < 1e-3 and watch["max_age_s"] < 1.0 and watch["warnings"] == {"clock_drift": 0,
                                                                                                "clock_stale": 0}
    assert gm["processes"]["fc"]["clock_offset_s"] == pytest.approx(SKEW_S + clock["offset_s"], abs=1e-3)
    # the same flight on one machine, with the same CURVE keys (encrypting a 0.9 MB frame costs milliseconds)
    ref = run_flight(compose([*COMMON, f"runtime.base_port={free_base_port()}", "runtime.show_status=false",
                              f"runtime.curve.keys_dir={keys}"]), tmp_path / "one").metrics
    t2, t1 = gm["timing"], ref["timing"]
    print(f"offset {clock['offset_s']:+.6f} s +- {clock['uncertainty_s']:.6f} (true {-SKEW_S:+.3f}); delay mean/p50/p95 "
          f"two machines {t2['delay_mean_s']:.4f}/{t2['delay_p50_s']:.4f}/{t2['delay_p95_s']:.4f} s, one "
          f"{t1['delay_mean_s']:.4f}/{t1['delay_p50_s']:.4f}/{t1['delay_p95_s']:.4f} s; est MAE "
          f"{gm['estimation']['position']['mae']:.4f} vs {ref['estimation']['position']['mae']:.4f} m, ctl MAE "
          f"{gm['control']['position']['mae']:.4f} vs {ref['control']['position']['mae']:.4f} m; fixes "
          f"{gm['consistency']['fixes_applied']} vs {ref['consistency']['fixes_applied']}")
    # capture on the ground to the flight computer, on its clock.  The delays are right to the offset's error (the
    # flight computer's clock is the ground's within 1 ms, above: the namespaces share one physical clock, so that
    # error is the delays' error, under the issue's 5 ms); an offset left unapplied would show as 0.3 s here.  Two
    # runs on two loaded cores (the two-machine one has a second supervisor and the clock service) differ by 2-6 ms
    for k in ("delay_mean_s", "delay_p50_s"):
        assert abs(t2[k] - t1[k]) < 0.015, (k, t2[k], t1[k])
    n2, n1 = gm["consistency"]["fixes_applied"], ref["consistency"]["fixes_applied"]
    assert n2 >= 0.9 * n1, (n2, n1)
    for part in ("estimation", "control"):
        a, b = ref[part]["position"]["mae"], gm[part]["position"]["mae"]
        assert abs(a - b) <= max(0.3 * a, 0.015), (part, a, b)
    assert vitlctl_children("two-machines") == []
