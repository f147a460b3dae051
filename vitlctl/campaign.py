"""``vitlctl campaign faults``: every fault scenario flown, over seeds, and what the failsafes made of it.

Each scenario is a ``faults`` option (``conf/faults/``) flown on the outback
mission with the oracle's fixes (the failsafes are under test, not the network),
its fault placed at the middle of the first leg (the first-fix faults at 0).
One row per flight: the failsafe taken, the time from the fault to its
detection, the stop reason, the worst estimate and tracking errors after the
fault, where it landed, whether the log holds every topic up to the stop, and
whether anything was left running.  ``EXPECTED`` is what each scenario must end
in (a controlled landing or a documented controlled stop); a row that does not
is a failure the table and the exit status show.
"""

from __future__ import annotations

import math
import multiprocessing as mp
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from vitlctl.config.faults import REALTIME_ONLY

DECK_CIRCLE_M = 1.6  # the landing circle's outer radius (vitlctl.scene.ship)
DETECT_SLACK_S = 0.2  # detection within vision_timeout_s + this (the target)
LOG_TOPICS = ("truth", "imu", "mocap", "estimate", "desired", "command")
# scenario (conf/faults/<name>) -> (overrides it needs, stop reasons it may end in, failsafe it must take or None)
EXPECTED: dict[str, tuple[tuple[str, ...], tuple[str, ...], str | None]] = {
    "none": ((), ("mission_complete",), None),
    "vision_blackout": ((), ("landed_failsafe_vision",), "vision_timeout"),
    "vision_blackout_backup": (("faults=vision_blackout", "failsafe.backup=mocap"), ("landed_failsafe_vision",),
                               "vision_timeout"),
    "link_blackout": ((), ("landed_failsafe_vision",), "vision_timeout"),
    "ground_kill": ((), ("landed_failsafe_vision",), "vision_timeout"),
    "instance_kill": (("failsafe.min_instances=2",), ("landed_failsafe_instances",), "instances"),
    "instances_kill_all": ((), ("landed_failsafe_vision",), "vision_timeout"),
    "outlier_burst": ((), ("mission_complete",), None),
    "out_of_order_burst": ((), ("mission_complete",), None),
    "bad_first_fix": ((), ("mission_complete",), None),
    "nan_first_fix": ((), ("mission_complete",), None),
    "imu_gap": ((), ("landed_failsafe_imu",), "imu"),
    "imu_nan": ((), ("mission_complete",), None),
    "plant_stall": ((), ("landed_failsafe_imu",), "imu"),
    "clock_jump": ((), ("landed_failsafe_vision",), "vision_timeout"),
    "recorder_kill": ((), ("mission_complete",), None),  # real time only: the flight flies on, the log in a new segment
    "disk_full": ((), ("landed_failsafe_log",), "recording"),  # the log ends at the fault; the failsafe lands
    # outliers the gate lets through (gate off) drag the vehicle 2 m to port, out of a box 1.5 m wide of the path:
    # motion capture sees it leave, the filter switches to it (backup) and the vehicle flies back in to land
    "geofence": (("faults=outlier_burst", "failsafe.backup=mocap", "faults.count=25", "faults.offset_m=[0,-2,0]", "estimator.gate_probability=0",
                  "failsafe.geofence_max_m=[3.5,1.5,3.5]"), ("landed_failsafe_geofence",), "geofence"),
}
AT_START = ("bad_first_fix", "nan_first_fix")  # faults of the first fix: at 0
# the process-level scenarios, flown in real time too (seed 0, one at a time), on a shorter outback
REALTIME = ("ground_kill", "instance_kill", "instances_kill_all", "recorder_kill", "plant_stall", "disk_full",
            "link_blackout", "vision_blackout", "outlier_burst", "clock_jump")  # the last three: a fix fault as an
#                                                                                  instance applies it
REALTIME_OVERRIDES = ("mission.leg_length_m=3", "mission.hover_s=1", "runtime.show_status=false")


@dataclass
class Row:
    scenario: str
    runtime: str
    seed: int
    failsafe: str  # the reason it fired for, or "none"
    action: str
    detect_s: float | None  # fault -> failsafe, where one fired
    stop_reason: str
    est_err_max_m: float | None  # worst |estimate - truth| after the fault
    track_err_max_m: float | None  # worst |truth - desired| after the fault
    log_gap_s: float | None  # the longest gap between logged plant states (a recorder restart leaves one)
    landed: bool  # on the ground at the end
    landed_xy_m: list[float]
    in_deck_circle: bool
    log_complete: bool
    left_running: int  # child processes or ports of the flight still alive after it
    ok: bool
    why: str  # what failed, or ""
    run_dir: str


def scenario_overrides(name: str) -> list[str]:
    extra = EXPECTED[name][0]
    if any(o.startswith("faults=") for o in extra):
        return list(extra)
    return [f"faults={name}", *extra]


def fault_time(cfg_overrides: list[str], name: str) -> float:
    """The middle of the first leg of the mission the overrides fly (0 for the first-fix faults)."""
    if name in AT_START:
        return 0.0
    from vitlctl.config import compose, validate
    from vitlctl.nodes.mission import plan
    from vitlctl.vehicle import Quadrotor

    typed = validate(compose(cfg_overrides))
    traj = plan(typed.mission, Quadrotor(typed.vehicle).gear_height)
    legs = [s for s in traj.segments if s.phase.startswith("leg")]
    seg = legs[0] if legs else next(s for s in traj.segments if s.phase == "hover")
    return round(seg.t0 + 0.5 * seg.duration_s, 2)


def _nearest(t_from: np.ndarray, t_to: np.ndarray) -> np.ndarray:
    return np.clip(np.searchsorted(t_to, t_from), 0, len(t_to) - 1)


def fly_scenario(name: str, seed: int, base: list[str], out_dir: str, runtime: str = "sim") -> dict:
    """Fly one scenario and judge it (runs in a worker process)."""
    from vitlctl.config import compose
    from vitlctl.config.faults import PROCESS_KINDS
    from vitlctl.pipeline import read_segments, run_flight

    overrides = [*base, *scenario_overrides(name), f"seed={seed}"]
    if runtime == "realtime":
        from vitlctl.runtime.wall import free_base_port

        overrides += ["runtime=realtime", *REALTIME_OVERRIDES, f"runtime.base_port={free_base_port()}"]
    at = fault_time(overrides, name)
    overrides.append(f"faults.at_s={at}")
    run_dir = Path(out_dir) / f"{name}-{runtime}-s{seed}"
    cfg = compose(overrides)
    res = run_flight(cfg, run_dir, record=True)
    m = res.metrics
    fs = m.get("failsafe", {})
    topics = read_segments(run_dir, [*LOG_TOPICS, "events"])
    truth, est, des = topics.get("truth", {}), topics.get("estimate", {}), topics.get("desired", {})
    end = float(m["duration_s"])
    est_err = track_err = None
    if truth and est:
        after = truth["t"] >= at
        ti = truth["t"][after]
        if ti.size:
            e = est["x"][_nearest(ti, est["t"])] - truth["x"][after]
            est_err = float(np.max(np.linalg.norm(e, axis=1)))
            d = des["x"][_nearest(ti, des["t"])] - truth["x"][after]
            track_err = float(np.max(np.linalg.norm(d, axis=1)))
    rec = m.get("recording") or {}
    logged_to = end
    if name == "disk_full":  # the log holds everything up to the fault, and says where and why it stopped
        logged_to = at if not rec.get("ok", True) and rec.get("detail") else math.inf
    log_ok = all(k in topics and float(topics[k]["t"][-1]) >= logged_to - 0.5 for k in LOG_TOPICS)
    if fs.get("fired") and name != "disk_full":
        kinds = list(topics.get("events", {}).get("kind", []))
        log_ok = log_ok and f"failsafe_{fs['reason']}" in kinds
    gap = float(np.max(np.diff(truth["t"]))) if truth and len(truth["t"]) > 1 else None
    xy = truth["x"][-1][:2] if truth else np.full(2, np.nan)
    landed = bool(truth and truth["on_ground"][-1])
    plant = m.get("nodes", {}).get("plant")
    if name == "disk_full" and plant:  # the log stopped at the fault: where the vehicle ended, from the plant
        xy, landed = np.asarray(plant["x_m"][:2]), bool(plant["on_ground"])
    left = len(mp.active_children())
    if runtime == "realtime":
        from vitlctl.config import validate
        from vitlctl.graph import flight_graph, processes
        from vitlctl.runtime.wall import ports_in_use

        typed = validate(cfg)
        left += len(ports_in_use(typed.runtime, processes(flight_graph(typed), typed)))
    detect = (float(fs["t_s"]) - at) if fs.get("fired") else None
    _extra, stops, must = EXPECTED[name]
    why = []
    if m["stop_reason"] not in stops:
        why.append(f"stop {m['stop_reason']} (expected {' or '.join(stops)})")
    if must is not None and fs.get("reason") != must:
        why.append(f"failsafe {fs.get('reason')} (expected {must})")
    if must is None and fs.get("fired"):
        why.append(f"failsafe {fs.get('reason')} fired (expected none)")
    vt = float(cfg.failsafe.vision_timeout_s)
    if detect is not None and must in ("vision_timeout",) and name not in PROCESS_KINDS + ("link_blackout",) \
            and detect > vt + DETECT_SLACK_S:
        why.append(f"detected {detect:.2f} s after the fault (target {vt + DETECT_SLACK_S:g} s)")
    if not landed:
        why.append("not on the ground at the end")
    if not log_ok:
        why.append("log incomplete")
    if left:
        why.append(f"{left} processes or ports left")
    row = Row(name, runtime, seed, fs.get("reason") or "none", fs.get("action") or "", detect, m["stop_reason"],
              est_err, track_err, gap, landed, [float(v) for v in xy], bool(np.hypot(*xy) <= DECK_CIRCLE_M), log_ok, left,
              not why, "; ".join(why), str(run_dir))
    return asdict(row)


def run_campaign(scenarios: list[str], seeds: list[int], base: list[str], out_dir: Path, workers: int = 2,
                 realtime: list[str] = (), progress=None) -> list[dict]:
    """Every (scenario, seed) in simulated time (those that exist there), plus ``realtime`` scenarios once in
    real time (seed 0, one at a time: each takes the machine's cores); rows in that order.  ``progress(row)`` as
    each flight ends (in the order they end)."""
    jobs = [(n, s, "sim") for n in scenarios if n not in REALTIME_ONLY for s in seeds]
    rows: list[dict] = []
    with ProcessPoolExecutor(max_workers=max(1, workers), mp_context=mp.get_context("spawn")) as pool:
        futs = [pool.submit(fly_scenario, n, s, base, str(out_dir), rt) for n, s, rt in jobs]
        if progress is not None:
            for f in as_completed(futs):
                progress(f.result())
        rows = [f.result() for f in futs]
    for n in realtime:
        rows.append(fly_scenario(n, seeds[0], base, str(out_dir), "realtime"))
        if progress is not None:
            progress(rows[-1])
    return rows


def summarise(rows: list[dict]) -> dict:
    """Per scenario and runtime: flights, all ok, detection median / worst, worst errors."""
    out: dict[str, dict] = {}
    for r in rows:
        key = f"{r['scenario']}/{r['runtime']}"
        out.setdefault(key, []).append(r)
    summary = {}
    for key, rs in out.items():
        det = [r["detect_s"] for r in rs if r["detect_s"] is not None]
        est = [r["est_err_max_m"] for r in rs if r["est_err_max_m"] is not None]
        summary[key] = {
            "flights": len(rs), "ok": sum(r["ok"] for r in rs),
            "detect_median_s": float(np.median(det)) if det else None,
            "detect_worst_s": float(np.max(det)) if det else None,
            "est_err_worst_m": float(np.max(est)) if est else None,
            "stop_reasons": sorted({r["stop_reason"] for r in rs}),
        }
    return summary


def fmt(v, digits: int = 2) -> str:
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return "-"
    return f"{v:.{digits}f}"
