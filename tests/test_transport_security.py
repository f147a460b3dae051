"""Security of the real-time transport: CURVE with a ZAP allow-list, key files, host and port checks.

Every key is generated into tmp_path; no key is in the repo.
"""

import dataclasses
import socket
import time
from pathlib import Path

import pytest
import zmq
import zmq.auth

from conftest import free_base_port
from vitlctl.config import ConfigError, compose, validate
from vitlctl.messages import Event
from vitlctl.runtime.wall import _keys, check_endpoints, key_names
from vitlctl.transport import (
    AuthContext,
    CurveKeys,
    Publisher,
    Subscriber,
    TransportError,
    check_keys_dir,
    generate_keys,
    key_files,
)


@pytest.fixture(scope="module")
def realtime():
    """The default real-time config and the processes its graph names."""
    from vitlctl.graph import flight_graph, processes

    typed = validate(compose(["runtime=realtime"]))
    return typed, processes(flight_graph(typed), typed)


def _pair(tmp_path, names=("plant", "fc")):
    keys_dir = tmp_path / "keys"
    generate_keys(keys_dir, list(names))
    return keys_dir


def _collect(sub, pub, n, period_s=0.01):
    """Publish ``n`` control events (one each ``period_s``) and return what ``sub`` received (waiting up to 1 s
    for the last)."""
    got = []
    for i in range(n):
        pub.send("control", Event(float(i), "land", "operator"))
        time.sleep(period_s)
        got += sub.drain()
    deadline = time.monotonic() + 1.0
    while len(got) < n and time.monotonic() < deadline:
        got += sub.drain()
        time.sleep(0.01)
    return got


def _joined(sub, pub, timeout_s=2.0):
    """Wait until ``sub``'s subscription has reached ``pub`` (CURVE handshake and ZAP done): a probe arrives."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        pub.send("control", Event(-1.0, "probe", ""))
        if sub.recv(timeout_ms=20) is not None:
            sub.drain()
            return True
    return False


def test_curve_round_trip_over_tcp_on_loopback(tmp_path):
    """With keys, loopback is CURVE too: the messages arrive whole, over an encrypted, authenticated link."""
    keys_dir = _pair(tmp_path)
    ep = f"tcp://127.0.0.1:{free_base_port()}"
    ctx = AuthContext()
    pub = Publisher(ctx, ep, CurveKeys(str(keys_dir), "plant"))
    sub = Subscriber(ctx, [ep], ["control"], CurveKeys(str(keys_dir), "fc", {ep: "plant"}))
    assert pub.sock.mechanism == zmq.CURVE and pub.sock.curve_server == 1
    assert sub.sock.mechanism == zmq.CURVE
    assert _joined(sub, pub)
    got = _collect(sub, pub, 20)
    assert [m.t for _, m in got] == [float(i) for i in range(20)]
    assert {(t, m.kind, m.detail) for t, m in got} == {("control", "land", "operator")}
    ctx.destroy(linger=0)


def test_a_client_whose_key_is_not_in_the_folder_receives_nothing(tmp_path):
    """The rogue has a fresh key pair and the publisher's public key; the ZAP handler refuses it while the allowed
    client, beside it on the same publisher, gets every message.  A plain (no CURVE) client gets nothing either."""
    keys_dir = _pair(tmp_path)
    rogue_dir = tmp_path / "rogue"
    generate_keys(rogue_dir, ["rogue"])
    (rogue_dir / "plant.key").write_bytes(key_files(keys_dir, "plant")[0].read_bytes())  # it knows the server's key
    ep = f"tcp://127.0.0.1:{free_base_port()}"
    server_ctx, client_ctx = AuthContext(), zmq.Context()
    pub = Publisher(server_ctx, ep, CurveKeys(str(keys_dir), "plant"))
    allowed = Subscriber(client_ctx, [ep], ["control"], CurveKeys(str(keys_dir), "fc", {ep: "plant"}))
    rogue = Subscriber(client_ctx, [ep], ["control"], CurveKeys(str(rogue_dir), "rogue", {ep: "plant"}))
    plain = Subscriber(client_ctx, [ep], ["control"])
    assert _joined(allowed, pub)
    time.sleep(0.2)  # the rogue's and the plain client's handshakes have had as long
    got = _collect(allowed, pub, 25)
    assert [m.t for _, m in got] == [float(i) for i in range(25)]
    assert rogue.drain() == [] and plain.drain() == []
    client_ctx.destroy(linger=0)
    server_ctx.destroy(linger=0)


def test_the_processes_keys_name_each_publisher_by_its_process(tmp_path, realtime):
    """``_keys``: no keys folder, no CURVE (loopback only); with one, each process its own pair and the publisher
    behind each endpoint by name."""
    typed, procs = realtime
    from vitlctl.runtime.wall import endpoints

    assert _keys(typed.runtime) is None
    rt = dataclasses.replace(typed.runtime, curve=dataclasses.replace(typed.runtime.curve, keys_dir=str(tmp_path)))
    eps = endpoints(rt, procs)
    keys = _keys(rt, "fc", eps)
    assert keys.name == "fc" and keys.servers[eps["plant"]] == "plant"
    assert keys.servers[eps["supervisor"]] == "supervisor"
    assert len(keys.servers) == len(procs) + 1


def test_a_missing_key_file_is_one_line(tmp_path):
    keys_dir = _pair(tmp_path)
    with pytest.raises(TransportError) as info:
        Publisher(AuthContext(), f"tcp://127.0.0.1:{free_base_port()}", CurveKeys(str(keys_dir), "ground"))
    assert str(info.value) == f"{keys_dir}/ground.key_secret: CURVE key file not found"
    with pytest.raises(TransportError) as info:
        CurveKeys(str(keys_dir), "fc", {"tcp://127.0.0.1:1": "recorder"}).server_public("tcp://127.0.0.1:1")
    assert str(info.value) == f"{keys_dir}/recorder.key: CURVE key file not found"
    with pytest.raises(TransportError) as info:
        check_keys_dir(tmp_path / "nowhere", ["fc"])
    assert str(info.value) == (f"{tmp_path}/nowhere: CURVE keys folder not found "
                               f"(make it with `vitlctl keys generate {tmp_path}/nowhere`)")


def test_a_secret_key_others_can_read_is_refused(tmp_path):
    keys_dir = _pair(tmp_path)
    secret = key_files(keys_dir, "plant")[1]
    secret.chmod(0o644)
    with pytest.raises(TransportError) as info:
        Publisher(AuthContext(), f"tcp://127.0.0.1:{free_base_port()}", CurveKeys(str(keys_dir), "plant"))
    assert str(info.value) == (f"{secret}: secret key file has mode 0644; it must be readable by its owner only "
                               f"(chmod 600 {secret})")
    secret.chmod(0o400)  # owner-only read is as good
    assert CurveKeys(str(keys_dir), "plant").own()[1] is not None
    keys_dir.chmod(0o777)  # whoever can write the folder can add a key to the allow-list
    with pytest.raises(TransportError) as info:
        check_keys_dir(keys_dir, ["plant"])
    assert str(info.value) == (f"{keys_dir}: keys folder has mode 0777; others could add a key to the allow-list "
                               f"(chmod 700 {keys_dir})")


def test_keys_generate_makes_one_pair_per_process_with_owner_only_secrets(tmp_path):
    from typer.testing import CliRunner

    from vitlctl.cli import app
    from vitlctl.config import ensure_registered

    ensure_registered()
    keys_dir = tmp_path / "keys"
    result = CliRunner().invoke(app, ["keys", "generate", str(keys_dir), "scheduling.instances=3"])
    assert result.exit_code == 0, result.output
    names = ["supervisor", "plant", "ground", "instance-0", "instance-1", "instance-2", "fc", "recorder"]
    assert sorted(p.name for p in keys_dir.iterdir()) == sorted([f"{n}.key" for n in names]
                                                                + [f"{n}.key_secret" for n in names])
    assert keys_dir.stat().st_mode & 0o777 == 0o700
    publics = set()
    for n in names:
        public, secret = key_files(keys_dir, n)
        assert secret.stat().st_mode & 0o777 == 0o600 and public.stat().st_mode & 0o777 == 0o644
        pub_key, no_secret = zmq.auth.load_certificate(public)
        same_pub, sec_key = zmq.auth.load_certificate(secret)
        assert no_secret is None and same_pub == pub_key and len(sec_key) == 40
        publics.add(pub_key)
    assert len(publics) == len(names)  # one pair per process, none shared
    check_keys_dir(keys_dir, names)  # usable as runtime.curve.keys_dir as made
    before = {p.name: p.read_bytes() for p in keys_dir.iterdir()}
    again = CliRunner().invoke(app, ["keys", "generate", str(keys_dir), "scheduling.instances=4"])
    assert again.exit_code == 0 and again.output.count("kept") == 8 and again.output.count("made") == 1
    assert all((keys_dir / n).read_bytes() == b for n, b in before.items())  # deployed keys are never replaced
    bad = CliRunner().invoke(app, ["keys", "generate", str(keys_dir), "scheduling.instances=0"])
    assert bad.exit_code == 2 and "scheduling.instances: must be >= 1, got 0" in bad.output


def _foreign_address() -> str:
    """An IPv4 address that no interface of this machine has (the kernel's table of local addresses, Linux)."""
    trie = Path("/proc/net/fib_trie")
    lines = trie.read_text().splitlines() if trie.is_file() else []
    local = {lines[i - 1].split()[-1] for i, line in enumerate(lines) if line.strip() == "/32 host LOCAL"}
    return next(a for a in ("10.1.2.3", "198.51.100.7", "203.0.113.9", "192.0.2.77") if a not in local)


def _rt(typed, **kw):
    curve = kw.pop("keys_dir", None)
    rt = dataclasses.replace(typed.runtime, base_port=free_base_port(), **kw)
    if curve is not None:
        rt = dataclasses.replace(rt, curve=dataclasses.replace(rt.curve, keys_dir=str(curve)))
    return rt


def test_a_host_that_is_not_this_machines_is_said_so(realtime):
    typed, procs = realtime
    host = _foreign_address()
    with pytest.raises(ConfigError) as info:
        check_endpoints(_rt(typed, ground_host=host), procs)
    assert str(info.value) == f"runtime.ground_host: {host} is not an address of this machine"
    with pytest.raises(ConfigError) as info:
        check_endpoints(_rt(typed, onboard_host="no-such-host.invalid"), procs)
    assert str(info.value).startswith("runtime.onboard_host: 'no-such-host.invalid' is not an address (cannot resolve")


def test_all_interfaces_without_keys_names_the_keys_it_needs(tmp_path, realtime):
    typed, procs = realtime
    with pytest.raises(ConfigError) as info:
        check_endpoints(_rt(typed, ground_host="0.0.0.0"), procs)
    assert str(info.value) == (
        "runtime.ground_host=0.0.0.0 is not loopback, so every process needs a CURVE key pair: set "
        "runtime.curve.keys_dir to a folder made by `vitlctl keys generate DIR` (pairs for supervisor, plant, "
        "ground, instance-0, instance-1, fc, recorder)")
    keys_dir = tmp_path / "keys"
    generate_keys(keys_dir, key_names(procs)[:-1])  # all but the recorder's
    with pytest.raises(ConfigError) as info:
        check_endpoints(_rt(typed, ground_host="0.0.0.0", keys_dir=keys_dir), procs)
    assert str(info.value) == f"runtime.curve.keys_dir: {keys_dir}/recorder.key: CURVE key file not found"
    generate_keys(keys_dir, key_names(procs))
    check_endpoints(_rt(typed, ground_host="0.0.0.0", keys_dir=keys_dir), procs)  # every pair there: no error


def test_a_busy_port_keeps_its_message(realtime):
    typed, procs = realtime
    rt = _rt(typed)
    with socket.socket() as holder:
        holder.bind(("127.0.0.1", rt.base_port + 1))
        holder.listen()
        with pytest.raises(ConfigError) as info:
            check_endpoints(rt, procs)
    assert str(info.value) == (f"runtime.base_port: port {rt.base_port + 1} (plant) already in use (another real-time "
                               f"run?); pick another base, e.g. runtime.base_port={rt.base_port + 100}")


def test_a_realtime_flight_on_a_foreign_host_stops_before_any_process(tmp_path, monkeypatch):
    """The flight's own check runs the host check first: not misreported as busy ports, and nothing started."""
    from vitlctl.pipeline import run_flight_realtime
    from vitlctl.runtime import supervisor

    started = []
    monkeypatch.setattr(supervisor.Supervisor, "run", lambda self, **kw: started.append(self))
    host = _foreign_address()
    typed = validate(compose(["runtime=realtime", "perception=oracle", f"runtime.onboard_host={host}",
                              f"runtime.base_port={free_base_port()}"]))
    with pytest.raises(ConfigError) as info:
        run_flight_realtime(typed, tmp_path)
    assert str(info.value) == f"runtime.onboard_host: {host} is not an address of this machine" and started == []


def test_a_keys_folder_under_home_may_be_given_with_a_tilde(tmp_path, monkeypatch):
    monkeypatch.setenv("HOME", str(tmp_path))
    assert generate_keys("~/keys", ["plant"]) == [("plant", True)]
    assert key_files("~/keys", "plant")[1] == tmp_path / "keys" / "plant.key_secret"
    check_keys_dir("~/keys", ["plant"])
    assert len(CurveKeys("~/keys", "plant").own()[1]) == 40
