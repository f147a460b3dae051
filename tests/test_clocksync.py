"""Clock offset estimation: the four-timestamp exchange, the low-delay filter, and the service over ZeroMQ.

Synthetic exchanges have a known server clock ``S(t) = t + c0 + r (t - t0)``
(client time t); the loopback tests shift the server's clock by +0.3 s.
"""

import math
import time

import numpy as np
import pytest
import zmq

from vitlctl.core.clocksync import ClockOffsetFilter, exchange, low_delay_offset, to_local
from vitlctl.runtime.clocksync import REPLY, REQUEST, ClockClient, ClockServer
from vitlctl.transport import AuthContext, CurveKeys, TransportError, generate_keys, key_files

OFFSET_S = 0.3
T0 = 1000.0


def _stamps(t1, d_out, d_back, hold_s=50e-6, c0=OFFSET_S, drift_ppm=0.0):
    """(t1, t2, t3, t4) arrays of exchanges sent at client times ``t1`` over one-way delays ``d_out``, ``d_back``."""
    r = drift_ppm * 1e-6
    t1 = np.asarray(t1, float)
    t2 = (t1 + d_out) + c0 + r * (t1 + d_out - T0)  # S(t1 + d_out)
    t3 = t2 + hold_s
    t4 = (t3 - c0 + r * T0) / (1 + r) + d_back  # S^-1(t3) + d_back
    return t1, t2, t3, t4


def _queued(rng, n, base_s=0.5e-3, queue_s=0.5e-3, period_s=0.1):
    """Send times on a 10 Hz grid; one-way delays a fixed part plus exponential queueing, each way on its own."""
    t1 = T0 + period_s * np.arange(n)
    return t1, base_s + rng.exponential(queue_s, n), base_s + rng.exponential(queue_s, n)


def _feed(f, stamps):
    return [f.add(*s) for s in zip(*stamps)]


# --------------------------------------------------------------------------- exchange


def test_a_symmetric_path_gives_the_exact_offset_and_the_round_trip_less_the_hold():
    offset, delay = exchange(*_stamps(10.0, 0.002, 0.002, hold_s=0.0005))
    assert offset == pytest.approx(OFFSET_S, abs=1e-12)
    assert delay == pytest.approx(0.004, abs=1e-12)
    assert exchange(1.0, 1.5, 1.5, 2.0) == (0.0, 1.0)  # offset 0 s, 1 s round trip, no hold


def test_an_asymmetric_path_is_wrong_by_half_the_asymmetry_and_within_the_bound():
    stamps = _stamps(10.0, 0.003, 0.001, hold_s=0.0002)
    offset, delay = exchange(*stamps)
    assert offset - OFFSET_S == pytest.approx(0.001, abs=1e-12)  # (3 ms - 1 ms) / 2
    assert delay == pytest.approx(0.004, abs=1e-12)
    f = ClockOffsetFilter(min_samples=1)
    assert f.add(*stamps)
    assert f.uncertainty_s == pytest.approx(0.002, abs=1e-12)  # half the round trip: the hard bound
    assert abs(f.offset_s - OFFSET_S) <= f.uncertainty_s


def test_bad_exchanges_are_one_line_errors_and_rounding_is_clamped():
    with pytest.raises(ValueError, match=r"^clock exchange: non-finite timestamp in \(t1, t2, t3, t4\) = "
                                         r"\(1.0, nan, 1.0, 2.0\)$"):
        exchange(1.0, math.nan, 1.0, 2.0)
    with pytest.raises(ValueError, match=r"^clock exchange: negative round-trip delay -0.5 s \(t4 - t1 = 0.5 s, "
                                         r"server hold 1 s\)$"):
        exchange(1.0, 5.0, 6.0, 1.5)
    with pytest.raises(ValueError, match=r"^clock exchange: server replied before it received \(t3 - t2 = -1 s\)$"):
        exchange(1.0, 6.0, 5.0, 8.0)
    assert exchange(1.0, 1.0, 1.0 + 1e-9, 1.0)[1] == 0.0  # 1 ns below zero: the stamps' rounding


def test_to_local_undoes_the_offset():
    offset, _ = exchange(*_stamps(10.0, 0.001, 0.001))
    assert to_local(12.5 + OFFSET_S, offset) == pytest.approx(12.5, abs=1e-12)
    assert to_local(0.3, 0.3) == 0.0


# --------------------------------------------------------------------------- filter


def test_the_filter_finds_the_offset_through_queueing_and_huge_outliers():
    rng = np.random.default_rng(18)
    t1, d_out, d_back = _queued(rng, 200)
    d_out[[150, 170, 190]] += [0.3, 0.5, 0.05]  # a blocked uplink
    d_back[[160, 180]] += [0.4, 0.2]  # a blocked downlink
    f = ClockOffsetFilter()
    assert all(_feed(f, _stamps(t1, d_out, d_back)))
    s = f.summary()
    assert abs(s["offset_s"] - OFFSET_S) < 0.2e-3
    assert abs(s["offset_s"] - OFFSET_S) <= s["uncertainty_s"] < 2e-3
    assert s["converged"] and (s["samples"], s["accepted"], s["rejected"]) == (64, 200, 0)
    assert s["delay_min_s"] >= 1e-3 and s["delay_min_s"] < s["delay_median_s"]
    assert math.isnan(s["drift_ppm"])  # 6.4 s of window: too short to fit a drift
    offsets = [exchange(*e)[0] for e in zip(*_stamps(t1[-64:], d_out[-64:], d_back[-64:]))]
    assert np.max(np.abs(np.subtract(offsets, OFFSET_S))) > 0.2  # the outliers' own offsets are off by 0.1-0.25 s
    assert abs(np.mean(offsets) - OFFSET_S) > 1e-3  # and a plain mean of the window by milliseconds


def test_it_converges_after_min_samples_and_not_before():
    rng = np.random.default_rng(1)
    f = ClockOffsetFilter(min_samples=8)
    assert math.isnan(f.offset_s) and math.isnan(f.uncertainty_s) and not f.converged
    stamps = list(zip(*_stamps(*_queued(rng, 8))))
    for s in stamps[:7]:
        f.add(*s)
    assert f.samples == 7 and f.uncertainty_s < 2e-3 and not f.converged
    f.add(*stamps[7])
    assert f.converged and abs(f.offset_s - OFFSET_S) <= f.uncertainty_s


def test_large_delays_alone_never_converge_and_stay_within_their_bound():
    rng = np.random.default_rng(2)
    f = ClockOffsetFilter()
    _feed(f, _stamps(*_queued(rng, 200, base_s=2.5e-3, queue_s=2e-3)))  # >= 5 ms round trips
    assert f.samples == 64 and not f.converged
    assert f.uncertainty_s > 2.5e-3
    assert abs(f.offset_s - OFFSET_S) <= f.uncertainty_s


def test_bad_exchanges_are_rejected_counted_and_leave_the_estimate_alone():
    rng = np.random.default_rng(3)
    f = ClockOffsetFilter()
    _feed(f, _stamps(*_queued(rng, 20)))
    before = f.summary()
    assert f.add(1.0, math.nan, 1.3, 1.01) is False
    assert f.add(1.0, math.inf, 1.3, 1.01) is False
    assert f.add(1.0, 1.3, 1.4, 1.05) is False  # held 0.1 s in a 0.05 s round trip: negative delay
    after = f.summary()
    assert (after["rejected"], after["accepted"], after["samples"]) == (3, 20, 20)
    assert after["offset_s"] == before["offset_s"] and after["uncertainty_s"] == before["uncertainty_s"]


def test_the_window_keeps_only_the_last_exchanges():
    f = ClockOffsetFilter(window=16, min_samples=4)
    t1 = T0 + 0.1 * np.arange(32)
    _feed(f, _stamps(t1[:16], 1e-3, 1e-3, c0=0.1))  # symmetric: each exchange exact
    assert f.offset_s == pytest.approx(0.1, abs=1e-12)
    _feed(f, _stamps(t1[16:], 1e-3, 1e-3, c0=0.2))
    assert f.samples == 16 and f.offset_s == pytest.approx(0.2, abs=1e-12)
    f.reset()
    assert f.samples == 0 and math.isnan(f.offset_s) and f.accepted == 32


def test_the_filter_is_the_pure_estimate_of_its_window():
    rng = np.random.default_rng(4)
    stamps = _stamps(*_queued(rng, 100))
    f = ClockOffsetFilter(window=40, drift_min_span_s=2.0)
    _feed(f, stamps)
    t1, t2, t3, t4 = (s[-40:] for s in stamps)
    off, dly = zip(*(exchange(*e) for e in zip(t1, t2, t3, t4)))
    est = low_delay_offset((t1 + t4) / 2, off, dly, drift_min_span_s=2.0)
    assert est.used == 10 and not math.isnan(est.drift_ppm)
    assert f.estimate() == est
    order = rng.permutation(40)  # the window's order does not matter
    again = low_delay_offset(((t1 + t4) / 2)[order], np.array(off)[order], np.array(dly)[order], 2.0)
    assert again.offset_s == pytest.approx(est.offset_s, abs=1e-12)
    assert again.drift_ppm == pytest.approx(est.drift_ppm, rel=1e-9)


def test_a_drift_is_fitted_and_the_offset_is_that_of_the_newest_exchange():
    rng = np.random.default_rng(5)
    t1, d_out, d_back = _queued(rng, 400, queue_s=0.1e-3)  # 40 s
    stamps = _stamps(t1, d_out, d_back, drift_ppm=20.0)
    f = ClockOffsetFilter(window=400)
    _feed(f, stamps)
    s = f.summary()
    true_now = OFFSET_S + 20e-6 * (s["t_s"] - T0)
    assert s["drift_ppm"] == pytest.approx(20.0, abs=0.5)
    assert abs(s["offset_s"] - true_now) < 20e-6
    assert abs(s["offset_s"] - true_now) <= s["uncertainty_s"] < 1e-3
    stale = ClockOffsetFilter(window=400, drift_min_span_s=math.inf)
    _feed(stale, stamps)
    assert math.isnan(stale.summary()["drift_ppm"])
    assert abs(stale.offset_s - true_now) > 0.3e-3  # the window's median lags 20 ppm x ~20 s


def test_bad_settings_are_one_line_errors():
    with pytest.raises(ValueError, match=r"^ClockOffsetFilter needs window >= 1 and 1 <= min_samples <= window "
                                         r"\(got window=4, min_samples=8\)$"):
        ClockOffsetFilter(window=4)
    with pytest.raises(ValueError, match=r"^ClockOffsetFilter needs max_uncertainty_s > 0 \(got 0.0\)$"):
        ClockOffsetFilter(max_uncertainty_s=0.0)
    with pytest.raises(ValueError, match=r"^ClockClient needs period_s > 0 and timeout_s > 0 \(got 0.0, 0.5\)$"):
        ClockClient(None, "tcp://127.0.0.1:1", period_s=0.0)


# --------------------------------------------------------------------------- over ZeroMQ


def _shifted():
    return time.monotonic() + OFFSET_S


def _until(pred, timeout_s):
    deadline = time.monotonic() + timeout_s
    while not pred():
        if time.monotonic() > deadline:
            return False
        time.sleep(0.005)
    return True


def _start_server(ctx, endpoint, keys=None):
    """A server on ``endpoint``; retried briefly, as the old one's port is closed by ZeroMQ's I/O thread."""
    for _ in range(50):
        try:
            return ClockServer(ctx, endpoint, clock=_shifted, keys=keys).start()
        except TransportError:
            time.sleep(0.01)
    return ClockServer(ctx, endpoint, clock=_shifted, keys=keys).start()


def test_loopback_estimates_the_shift_and_recovers_from_a_server_restart():
    ctx = zmq.Context()
    server = ClockServer(ctx, "tcp://127.0.0.1:*", clock=_shifted).start()
    ep = server.endpoint
    assert ep.startswith("tcp://127.0.0.1:") and not ep.endswith("*")
    client = ClockClient(ctx, ep, period_s=0.02, timeout_s=0.15, filter=ClockOffsetFilter(max_uncertainty_s=1e-3))
    t0 = time.monotonic()
    try:
        client.start()
        assert client.wait_converged(1.0)
        time.sleep(max(0.0, 1.0 - (time.monotonic() - t0)))
        s = client.estimate()
        assert abs(s["offset_s"] - OFFSET_S) < 1e-3
        assert abs(s["offset_s"] - OFFSET_S) <= s["uncertainty_s"] < 1e-3  # one clock: the bound must hold
        assert s["converged"] and 0 < s["delay_min_s"] <= s["delay_median_s"]
        assert s["samples"] >= 30 and (s["timeouts"], s["stale"], s["malformed"], s["rejected"]) == (0, 0, 0, 0)
        assert s["age_s"] < 0.25 and server.answered >= s["accepted"]

        server.stop()
        assert _until(lambda: client.timeouts >= 2, 1.0)
        assert client.estimate()["age_s"] > 0.15
        server = _start_server(ctx, ep)  # a new server (new id) on the same endpoint
        assert _until(lambda: client.server_changes == 1 and client.estimate()["converged"], 2.0)
        s = client.estimate()
        assert abs(s["offset_s"] - OFFSET_S) <= s["uncertainty_s"] < 1e-3
        assert s["age_s"] < 0.25 and s["stale"] == 0
    finally:
        client.stop()
        server.stop()
        ctx.destroy(linger=0)


def test_a_malformed_request_is_counted_and_the_server_keeps_answering():
    ctx = zmq.Context()
    server = ClockServer(ctx, "tcp://127.0.0.1:*", clock=_shifted).start()
    dealer, req = ctx.socket(zmq.DEALER), ctx.socket(zmq.REQ)
    try:
        for sock in (dealer, req):
            sock.setsockopt(zmq.LINGER, 0)
            sock.setsockopt(zmq.RCVTIMEO, 1000)
            sock.connect(server.endpoint)
        dealer.send(b"xx")  # 2 bytes, not a request
        dealer.send_multipart([b"", b"0123456789abcdefg"])  # 17 bytes
        assert _until(lambda: server.malformed == 2, 1.0)
        t1 = time.monotonic()
        dealer.send(REQUEST.pack(7, t1))
        seq, t1_back, server_id, t2, t3 = REPLY.unpack(dealer.recv())
        t4 = time.monotonic()
        assert (seq, t1_back, server_id) == (7, t1, server.id)
        offset, delay = exchange(t1, t2, t3, t4)
        assert abs(offset - OFFSET_S) <= delay / 2 and 0 <= t3 - t2 < delay
        req.send(REQUEST.pack(8, 1.5))  # a REQ client's envelope comes back too
        assert REPLY.unpack(req.recv())[:3] == (8, 1.5, server.id)
        assert (server.malformed, server.answered) == (2, 2)
    finally:
        dealer.close()
        req.close()
        server.stop()
        ctx.destroy(linger=0)


def test_an_endpoint_off_this_machine_needs_keys():
    ctx = zmq.Context()
    try:
        with pytest.raises(TransportError, match=r"^tcp://192.0.2.1:5999: not loopback, so CURVE keys are required"):
            ClockServer(ctx, "tcp://192.0.2.1:5999").start()
        with pytest.raises(TransportError, match=r"^tcp://192.0.2.1:5999: not loopback, so CURVE keys are required"):
            ClockClient(ctx, "tcp://192.0.2.1:5999").start()
    finally:
        ctx.destroy(linger=0)


def test_with_keys_the_exchange_is_curve_and_a_stranger_gets_no_answer(tmp_path):
    keys_dir, rogue_dir = tmp_path / "keys", tmp_path / "rogue"
    generate_keys(keys_dir, ["ground", "fc"])
    generate_keys(rogue_dir, ["rogue"])
    (rogue_dir / "ground.key").write_bytes(key_files(keys_dir, "ground")[0].read_bytes())  # it knows the server
    ctx = AuthContext()
    server = ClockServer(ctx, "tcp://127.0.0.1:*", clock=_shifted, keys=CurveKeys(str(keys_dir), "ground")).start()
    ep = server.endpoint
    fc = ClockClient(ctx, ep, period_s=0.02, timeout_s=0.15, keys=CurveKeys(str(keys_dir), "fc", {ep: "ground"}))
    rogue = ClockClient(ctx, ep, period_s=0.02, timeout_s=0.15, keys=CurveKeys(str(rogue_dir), "rogue", {ep: "ground"}))
    try:
        fc.start()
        rogue.start()
        assert fc.wait_converged(1.5)
        assert abs(fc.estimate()["offset_s"] - OFFSET_S) < 1e-3
        assert _until(lambda: rogue.timeouts >= 2, 1.0)
        assert rogue.estimate()["accepted"] == 0 and server.malformed == 0
    finally:
        fc.stop()
        rogue.stop()
        server.stop()
        ctx.destroy(linger=0)


def test_the_clock_watch_warns_once_per_episode_of_drift_or_silence_and_keeps_the_worst():
    from vitlctl.core.clocksync import ClockWatch

    w = ClockWatch(flown_offset_s=-0.3, drift_max_s=0.002, stale_s=2.0)
    # a clock 30 ppm fast drifts 0.03 ms a second: 66 s of it stays under 2 ms, then it warns, once
    got = [w.update({"offset_s": -0.3 + 30e-6 * t, "age_s": 0.05}) for t in range(0, 80)]
    warned = [t for t, g in enumerate(got) if g]
    assert warned == [67] and got[67][0][0] == "clock_drift" and "+2.01 ms" in got[67][0][1]
    assert w.max_drift_s == pytest.approx(30e-6 * 79) and w.warnings == {"clock_drift": 1, "clock_stale": 0}
    # back within the limit (the ground's clock re-measured), then out again: a second episode
    assert w.update({"offset_s": -0.3, "age_s": 0.05}) == []
    assert [k for k, _ in w.update({"offset_s": -0.297, "age_s": 0.05})] == ["clock_drift"]
    # the link goes quiet: one stale warning however long it lasts; NaN offsets (no estimate yet) are no drift
    quiet = [w.update({"offset_s": math.nan, "age_s": a}) for a in (1.0, 2.5, 3.5, 9.0)]
    assert [[k for k, _ in q] for q in quiet] == [[], ["clock_stale"], [], []]
    assert w.summary() == {"flown_offset_s": -0.3, "max_drift_s": pytest.approx(0.003), "max_age_s": 9.0,
                           "warnings": {"clock_drift": 2, "clock_stale": 1}}
