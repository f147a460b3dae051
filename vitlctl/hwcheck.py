"""``vitlctl hw check``: each device of the configured hardware measured for a few seconds, one line each.

A device line has its rate, its latency and a sanity figure (the IMU's gravity norm and gyro bias at rest,
the motion-capture bodies seen and their jitter, the link's round trip and clock offset, the camera's frame
rate, the autopilot's heartbeat and command round trip), and a verdict against the limits below.

The hardware option's class says what to measure: ``checks(cfg, duration_s, role) -> list[DeviceCheck]``
beside its ``nodes()`` (``vitlctl_mock.hardware.MockHardware``, ``vitlctl_lab.hardware.LabHardware``); the
ground-onboard link is the runtime's and is checked here for every option.  The judging functions are pure:
arrays in, a ``DeviceCheck`` out.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field

import numpy as np

G = 9.80665  # standard gravity [m/s^2]; a VN-100 at rest reads it within its bias
GRAVITY_TOL_MPS2 = 0.2  # |norm of the mean specific force - G| at rest (VN-100 accel bias: 0.02 m/s^2 typical)
GYRO_BIAS_MAX_DEG_S = 1.0  # mean rate at rest (VN-100 in-run bias ~10 deg/h; 1 deg/s: a fault or motion)
AT_REST_ACCEL_STD_MPS2 = 0.3  # per-axis std of the specific force above which the sensor is not at rest
RATE_TOL = 0.05  # a measured rate within 5 % of the configured one
MOCAP_JITTER_MAX_MM = 2.0  # position std of a resting body (Vicon: ~0.2 mm)
MOCAP_DROPOUT_MAX = 0.05  # share of frames without the body
LINK_RTT_MAX_MS = 50.0  # a ground-onboard round trip above this is no flyable link
CAMERA_RATE_MIN = 0.9  # the measured frame rate against the configured one
HEARTBEAT_MIN_HZ = 0.5  # MAVLink heartbeats are 1 Hz at least


@dataclass
class DeviceCheck:
    """One device's line: what was measured, its figures and the verdict (``detail``: why it failed)."""

    device: str  # imu, mocap, link, camera, motors
    source: str  # what answered: "VN-100 on /dev/ttyUSB0", "simulated (hardware=mock)"
    ok: bool
    figure: str  # the sanity figure in words
    rate_hz: float | None = None
    latency_ms: float | None = None
    detail: str = ""
    values: dict = field(default_factory=dict)

    def as_dict(self) -> dict:
        return asdict(self)


def failed(device: str, source: str, detail: str) -> DeviceCheck:
    """A device that could not be measured at all (not found, no answer): the reason is the line."""
    return DeviceCheck(device, source, False, "-", detail=detail)


def _rate_problem(measured: float, expected: float | None, what: str, tol: float = RATE_TOL) -> str:
    if expected and not abs(measured - expected) <= tol * expected:
        return f"{what} {measured:.1f} Hz, configured {expected:g} Hz"
    return ""


def _join(*problems: str) -> str:
    return "; ".join(p for p in problems if p)


def judge_imu(t_s: np.ndarray, gyro: np.ndarray, accel: np.ndarray, expected_rate_hz: float | None,
              source: str, latency_ms: float | None = None, errors: str = "") -> DeviceCheck:
    """An IMU at rest: ``t_s`` its sample stamps, ``gyro`` [rad/s] and ``accel`` [m/s^2] ``(n, 3)`` in the body.
    Figures: the gravity norm (the norm of the mean specific force), the gyro bias (the norm of the mean rate),
    the rate from the stamps.  ``errors``: the driver's own complaint (CRC errors, say), failing the line."""
    t_s, gyro, accel = np.asarray(t_s, float), np.asarray(gyro, float), np.asarray(accel, float)
    if len(t_s) < 10:
        return failed("imu", source, f"{len(t_s)} samples in the check (10 needed)")
    rate = (len(t_s) - 1) / (t_s[-1] - t_s[0]) if t_s[-1] > t_s[0] else math.nan
    g = float(np.linalg.norm(accel.mean(axis=0)))
    bias = float(np.degrees(np.linalg.norm(gyro.mean(axis=0))))
    accel_std = float(accel.std(axis=0).max())
    gyro_std = float(np.degrees(gyro.std(axis=0).max()))
    problems = _join(
        _rate_problem(rate, expected_rate_hz, "rate") if math.isfinite(rate) else "stamps do not advance",
        f"gravity {g:.3f} m/s^2, {G:.3f} +- {GRAVITY_TOL_MPS2:g} expected" if abs(g - G) > GRAVITY_TOL_MPS2 else "",
        f"gyro bias {bias:.2f} deg/s > {GYRO_BIAS_MAX_DEG_S:g}" if bias > GYRO_BIAS_MAX_DEG_S else "",
        f"not at rest (accel std {accel_std:.2f} m/s^2)" if accel_std > AT_REST_ACCEL_STD_MPS2 else "",
        errors)
    return DeviceCheck("imu", source, not problems, f"gravity {g:.3f} m/s^2, gyro bias {bias:.3f} deg/s",
                       rate_hz=rate, latency_ms=latency_ms, detail=problems,
                       values={"samples": int(len(t_s)), "gravity_mps2": g, "gyro_bias_deg_s": bias,
                               "accel_std_mps2": accel_std, "gyro_std_deg_s": gyro_std})


def judge_mocap(t_s: np.ndarray, p_m: np.ndarray, expected_rate_hz: float | None, source: str, *, body: str,
                bodies_seen: list[str], dropouts: int = 0, latency_ms: float | None = None,
                rate_tol: float = RATE_TOL) -> DeviceCheck:
    """A resting rigid body ``body``: its frame stamps ``t_s`` and positions ``p_m`` ``(n, 3)``; the jitter is
    the largest per-axis position std, the interval jitter the std of the frame intervals; the frame rate within
    ``rate_tol`` (a share) of ``expected_rate_hz``."""
    t_s, p_m = np.asarray(t_s, float), np.asarray(p_m, float).reshape(-1, 3)
    seen = ", ".join(bodies_seen) or "none"
    if len(t_s) < 3:
        return failed("mocap", source, f"body {body!r} in {len(t_s)} frames (bodies streamed: {seen})")
    rate = (len(t_s) - 1) / (t_s[-1] - t_s[0]) if t_s[-1] > t_s[0] else math.nan
    jitter_mm = float(1e3 * p_m.std(axis=0).max())
    interval_ms = float(1e3 * np.diff(t_s).std())
    share = dropouts / (dropouts + len(t_s))
    problems = _join(
        _rate_problem(rate, expected_rate_hz, "frame rate", rate_tol) if math.isfinite(rate) else
        "stamps do not advance",
        f"jitter {jitter_mm:.2f} mm > {MOCAP_JITTER_MAX_MM:g}" if jitter_mm > MOCAP_JITTER_MAX_MM else "",
        f"body missing in {100 * share:.1f} % of frames" if share > MOCAP_DROPOUT_MAX else "")
    return DeviceCheck("mocap", source, not problems,
                       f"{len(bodies_seen)} bodies ({seen}), {body}: jitter {jitter_mm:.2f} mm, "
                       f"interval std {interval_ms:.2f} ms", rate_hz=rate, latency_ms=latency_ms, detail=problems,
                       values={"frames": int(len(t_s)), "dropouts": int(dropouts), "bodies": list(bodies_seen),
                               "jitter_mm": jitter_mm, "interval_std_ms": interval_ms})


def judge_link(summary: dict, source: str, rate_hz: float | None = None) -> DeviceCheck:
    """The ground-onboard clock exchange (``vitlctl.core.clocksync.ClockOffsetFilter.summary()``): the round
    trip, the clock offset with its uncertainty, converged or not."""
    n = summary.get("samples", 0)
    if not n:
        return failed("link", source, f"no clock exchange answered ({summary.get('timeouts', 0)} timeouts)")
    rtt = 1e3 * summary["delay_min_s"]
    rtt_med = 1e3 * summary["delay_median_s"]
    off, unc = 1e3 * summary["offset_s"], 1e3 * summary["uncertainty_s"]
    problems = _join("clock offset not converged" if not summary.get("converged") else "",
                     f"round trip {rtt_med:.1f} ms > {LINK_RTT_MAX_MS:g}" if rtt_med > LINK_RTT_MAX_MS else "")
    return DeviceCheck("link", source, not problems,
                       f"round trip {rtt_med:.2f} ms (min {rtt:.2f}), clock offset {off:+.3f} +- {unc:.3f} ms",
                       rate_hz=rate_hz, latency_ms=rtt_med / 2, detail=problems, values=dict(summary))


def judge_camera(t_s: np.ndarray, shape: tuple, expected_rate_hz: float | None, source: str,
                 errors: int = 0, latency_ms: float | None = None) -> DeviceCheck:
    """Frames from a camera or a renderer: their stamps and the image shape."""
    t_s = np.asarray(t_s, float)
    if len(t_s) < 2:
        return failed("camera", source, f"{len(t_s)} frames in the check")
    rate = (len(t_s) - 1) / (t_s[-1] - t_s[0]) if t_s[-1] > t_s[0] else math.nan
    slow = expected_rate_hz and not rate >= CAMERA_RATE_MIN * expected_rate_hz
    problems = _join(f"{rate:.1f} frames/s, {expected_rate_hz:g} needed" if slow else "",
                     f"{errors} frames failed" if errors else "")
    h, w = shape[:2]
    return DeviceCheck("camera", source, not problems, f"{w}x{h}, {rate:.1f} frames/s", rate_hz=rate,
                       latency_ms=latency_ms, detail=problems,
                       values={"frames": int(len(t_s)), "errors": int(errors), "width": int(w), "height": int(h)})


def judge_motors(heartbeats: int, duration_s: float, rtts_s: list[float], source: str,
                 armed: bool = False) -> DeviceCheck:
    """An autopilot: the heartbeats it sent during the check and the command round trips (None: unanswered)."""
    hb_hz = heartbeats / duration_s if duration_s > 0 else math.nan
    answered = [r for r in rtts_s if r is not None]
    rtt_ms = 1e3 * float(np.median(answered)) if answered else math.nan
    problems = _join(f"heartbeat {hb_hz:.2f} Hz < {HEARTBEAT_MIN_HZ:g}" if not hb_hz >= HEARTBEAT_MIN_HZ else "",
                     f"{len(rtts_s) - len(answered)} of {len(rtts_s)} commands unanswered"
                     if len(answered) < len(rtts_s) else "",
                     "armed before the check (disarm it)" if armed else "")
    return DeviceCheck("motors", source, not problems,
                       f"heartbeat {hb_hz:.1f} Hz, command round trip {rtt_ms:.1f} ms", rate_hz=hb_hz,
                       latency_ms=rtt_ms / 2 if answered else None, detail=problems,
                       values={"heartbeats": int(heartbeats), "commands": len(rtts_s), "answered": len(answered),
                               "rtt_ms": rtt_ms, "armed": bool(armed)})


# -- the edge: measure (I/O), print --------------------------------------------------------------------------------
ROLES = ("both", "ground", "onboard")


def link_check(rt, duration_s: float, role: str, server_clock=None, fc: str = "fc") -> DeviceCheck | None:
    """The ground-onboard link: the onboard side exchanges clock stamps with the ground's clock service for the
    check's duration.  ``both`` (one machine) serves and asks; ``ground`` serves only (the onboard machine's
    check asks it, so it reports nothing itself); ``onboard`` asks a ground running ``hw check --role ground``
    or a flight.  ``server_clock``: the ground's clock (tests inject an offset).  With ``runtime.curve.keys_dir``
    the exchange is CURVE's, as in a flight: served as the supervisor, asked as the flight computer ``fc``."""
    import time

    from vitlctl.runtime.clocksync import ClockClient, ClockServer
    from vitlctl.runtime.wall import SUPERVISOR, _keys, clock_endpoint
    from vitlctl.transport import AuthContext, TransportError

    ep = clock_endpoint(rt)
    ctx = AuthContext()
    server = client = None
    try:
        if role in ("both", "ground"):
            server = ClockServer(ctx, ep, keys=_keys(rt, SUPERVISOR),
                                 **({"clock": server_clock} if server_clock else {}))
            server.start()
        if role == "ground":
            time.sleep(duration_s)
            return None
        keys = _keys(rt, fc)
        if keys is not None:
            keys.servers[ep] = SUPERVISOR
        client = ClockClient(ctx, ep, period_s=min(0.1, duration_s / 25), keys=keys)  # 25 exchanges at least
        client.start()
        time.sleep(duration_s)
        summary = client.estimate()
        source = f"clock exchange with {ep}" + (" (served here)" if server is not None else "")
        return judge_link(summary, source, rate_hz=summary.get("samples", 0) / duration_s)
    except TransportError as exc:
        return failed("link", f"clock exchange with {ep}", str(exc))
    finally:
        if client is not None:
            client.stop()
        if server is not None:
            server.stop()
        ctx.destroy(linger=0)


def device_checks(cfg, duration_s: float, role: str) -> list[DeviceCheck]:
    """The hardware option's own lines (``checks()`` of its class) for ``role``'s machine, without the link."""
    from vitlctl.config import ConfigError, target_of

    hardware = target_of(cfg.hardware)
    if not hasattr(hardware, "checks"):
        raise ConfigError(f"hardware: {hardware.__module__}.{hardware.__name__} has no checks() for vitlctl hw check")
    return list(hardware.checks(cfg, duration_s, role))


def run_checks(cfg, duration_s: float, role: str = "both", server_clock=None) -> list[DeviceCheck]:
    """Every device of ``cfg.hardware`` that sits on ``role``'s machine (``both``: one machine), then the link."""
    out = device_checks(cfg, duration_s, role)
    link = link_check(cfg.runtime, duration_s, role, server_clock)
    if link is not None:
        out.append(link)
    return out


def _num(x: float | None, fmt: str) -> str:
    return "-" if x is None or not math.isfinite(x) else format(x, fmt)


def print_table(rows: list[DeviceCheck], console, title: str) -> None:
    from rich.table import Table

    table = Table(title=title)
    for col, justify in (("device", "left"), ("source", "left"), ("rate Hz", "right"), ("latency ms", "right"),
                         ("figure", "left"), ("result", "left")):
        table.add_column(col, justify=justify, overflow="fold")
    for r in rows:
        table.add_row(r.device, r.source, _num(r.rate_hz, ".1f"), _num(r.latency_ms, ".2f"), r.figure,
                      "[green]pass[/]" if r.ok else f"[red]FAIL[/] {r.detail}")
    console.print(table)
