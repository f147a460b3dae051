"""Benchmarks of the real-time processes: ``vitlctl bench inference`` and ``vitlctl soak``.
"""

from __future__ import annotations

import os
import time
from pathlib import Path

import numpy as np

from vitlctl.runtime.supervisor import Supervisor
from vitlctl.runtime.wall import SUPERVISOR, _Clock, _keys


class _Stream:
    """Ground (camera flying the mission), N instances and optionally the plant + FC, with this process as the sink."""

    def __init__(self, cfg, run_dir: Path, with_fc: bool):
        self.cfg = cfg
        self.n = int(cfg.scheduling.instances)
        self.sup = Supervisor(cfg, Path(run_dir), console=None)
        self.with_fc = with_fc

    def __enter__(self):
        from vitlctl.transport import AuthContext, Publisher, Subscriber

        sup, cfg = self.sup, self.cfg
        runs = ("ground", "instance", "nodes") if self.with_fc else ("ground", "instance")
        sup.children = {p.name: sup.supervised(p, scripted=True) for p in sup.procs if p.role.runs in runs}
        self.ctx = AuthContext()
        keys = _keys(cfg.runtime, SUPERVISOR, sup.eps)
        self.ctl = Publisher(self.ctx, sup.eps[SUPERVISOR], keys)
        self.status = Subscriber(self.ctx, [sup.eps[x] for x in sup.children], ["status."], keys)
        self.fixes = Subscriber(self.ctx, [sup.eps[x] for x in sup.instances], ["fix"], keys)
        time.sleep(0.2)
        for c in sup.children.values():
            sup._start(c)
        self.clock = _Clock(sup._start_all(self.ctl, self.status))
        return self

    def poll_status(self) -> None:
        for topic, msg in self.status.drain():
            if topic.startswith("status.") and msg.t >= 0:
                self.sup.status[msg.role] = msg.values

    def rss_mb(self) -> dict[str, float]:
        """Resident memory of each process [MB] (from /proc)."""
        out = {}
        page = os.sysconf("SC_PAGE_SIZE") / 1e6
        for name, c in self.sup.children.items():
            try:
                out[name] = int(open(f"/proc/{c.proc.pid}/statm").read().split()[1]) * page
            except (OSError, ValueError, IndexError):
                out[name] = float("nan")
        return out

    def __exit__(self, *exc):
        from vitlctl.messages import Event

        workers = list(self.sup.children.values())
        deadline = time.monotonic() + 10.0
        while any(w.proc.is_alive() for w in workers) and time.monotonic() < deadline:
            self.ctl.send("control", Event(0.0, "stop", "bench"))
            time.sleep(0.1)
        for w in workers:
            if w.proc.is_alive():
                w.proc.kill()
            w.proc.join(timeout=5)
        self.ctx.destroy(linger=0)
        return False


def bench_inference(typed_cfg, instances: list[int], duration_s: float, run_dir: Path, warmup_s: float = 3.0,
                    progress=None) -> dict:
    """Fix rate and delay of N staggered estimator instances, without and with the flight controller.

    For each N the ground renders frames along the mission (looped) on a grid
    fast enough to keep every instance busy (``scheduling.rate_hz``), N
    instance processes estimate, and this process, in the filter's seat,
    times each fix from capture to arrival.  "with FC" also runs the plant
    and the flight computer (DKF + controller at 200 Hz) beside them, as on
    the vehicle.  Returns ``{"rows": [{"instances", "with_fc", "frequency_hz",
    "delay_s", "delay_p95_s", ...}]}``.  ``progress(instances, with_fc, fraction, fixes)`` on every turn of the
    loop (the fraction of that configuration's run, its fixes so far).
    """
    import dataclasses as dc

    rows = []
    for n in instances:
        for with_fc in (False, True):
            cfg = dc.replace(typed_cfg, scheduling=dc.replace(typed_cfg.scheduling, instances=n))
            with _Stream(cfg, run_dir, with_fc) as st:
                caps, arrivals = [], []
                end = warmup_s + duration_s
                while st.clock.now() < end:
                    m = st.fixes.recv(timeout_ms=50)
                    now = st.clock.now()
                    if m is not None and now >= warmup_s:
                        caps.append(m[1].t)
                        arrivals.append(now)
                    if progress is not None:
                        progress(n, with_fc, min(1.0, max(0.0, now / end)), len(arrivals))
                st.poll_status()
                status = dict(st.sup.status)
            arr = np.asarray(arrivals)
            delay = arr - np.asarray(caps) if arr.size else np.zeros(0)
            inst = [status.get(name, {}) for name in st.sup.instances]
            rows.append({
                "instances": n,
                "with_fc": with_fc,
                "frequency_hz": float(arr.size / duration_s),
                "delay_s": float(delay.mean()) if delay.size else float("nan"),
                "delay_p50_s": float(np.percentile(delay, 50)) if delay.size else float("nan"),
                "delay_p95_s": float(np.percentile(delay, 95)) if delay.size else float("nan"),
                "service_ms_mean": float(np.mean([i.get("service_ms", np.nan) for i in inst])),
                "fixes": int(arr.size),
                "dropped_frames": int(sum(i.get("dropped", 0) for i in inst)),
                "fc_deadline_misses": sum(int(v.get("deadline_misses_200hz", 0)) for v in status.values()),
            })
    return {"rows": rows, "duration_s": duration_s, "commanded_rate_hz": float(typed_cfg.scheduling.rate_hz)}


def soak(typed_cfg, duration_s: float, window_s: float, run_dir: Path, progress=None, tick=None) -> dict:
    """Run the staggered instances and the flight computer at the commanded rate for a long time.

    Per window: achieved fix rate, delay mean and p95, dropped frames, and the
    resident memory of every process; plus the linear trend of each over the
    run (per hour), which should be nil: the grid holds the rate and nothing
    accumulates.  ``progress(fraction, window)`` as each window closes; ``tick(fraction, fixes)`` on every other
    turn of the loop (``fixes``: those of the open window so far), for a display between windows.
    """
    windows = []
    interrupted = False
    with _Stream(typed_cfg, run_dir, with_fc=True) as st:
        caps, arrivals = [], []
        w_start = 0.0
        try:
            while st.clock.now() < duration_s:
                m = st.fixes.recv(timeout_ms=50)
                now = st.clock.now()
                if m is not None:
                    caps.append(m[1].t)
                    arrivals.append(now)
                if now - w_start >= window_s:
                    st.poll_status()
                    arr = np.asarray(arrivals)
                    d = arr - np.asarray(caps) if arr.size else np.zeros(0)
                    inst = [st.sup.status.get(name, {}) for name in st.sup.instances]
                    windows.append({
                        "t_end_s": now,
                        "frequency_hz": float(arr.size / (now - w_start)),
                        "delay_mean_s": float(d.mean()) if d.size else float("nan"),
                        "delay_p95_s": float(np.percentile(d, 95)) if d.size else float("nan"),
                        "dropped_total": int(sum(i.get("dropped", 0) for i in inst)),
                        "rss_mb": st.rss_mb(),
                    })
                    caps, arrivals = [], []
                    w_start = now
                    if progress is not None:
                        progress(min(1.0, now / duration_s), windows[-1])
                elif tick is not None:  # (the clock is negative until the processes' common start)
                    tick(min(1.0, max(0.0, now / duration_s)), len(arrivals))
        except KeyboardInterrupt:  # Ctrl-C: keep the windows measured so far
            interrupted = True

    def trend(values):
        """Slope per hour over the windows that measured the value (a window with no fix has no delay)."""
        t = np.array([w["t_end_s"] for w in windows]) / 3600.0
        v = np.asarray(values, dtype=float)
        ok = np.isfinite(v)
        return float(np.polyfit(t[ok], v[ok], 1)[0]) if ok.sum() >= 3 else float("nan")

    rss_total = [sum(v for v in w["rss_mb"].values() if v == v) for w in windows]
    return {
        "commanded_rate_hz": float(typed_cfg.scheduling.rate_hz),
        "instances": int(typed_cfg.scheduling.instances),
        "duration_s": duration_s,
        "interrupted": interrupted,
        "window_s": window_s,
        "windows": windows,
        "trend_per_hour": {
            "frequency_hz": trend([w["frequency_hz"] for w in windows]),
            "delay_mean_s": trend([w["delay_mean_s"] for w in windows]),
            "rss_total_mb": trend(rss_total),
        },
    }
