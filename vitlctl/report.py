"""Reports of recorded flights: the evaluation table recomputed from the MCAP, and the paper's figures.

Everything here reads a run folder (``config.yaml``, ``flight.mcap``) and writes
into ``RUN_DIR/report/``; it never needs the flight's process.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import yaml  # noqa: E402

from vitlctl.core import so3  # noqa: E402
from vitlctl.evaluation import align, evaluate, nees_series  # noqa: E402
from vitlctl.frames import camera_rotation_forward  # noqa: E402
from vitlctl.records import LogHealth, read_log_arrays  # noqa: E402

COLORS = {"truth": "tab:blue", "estimate": "tab:red", "measurement": "black", "desired": "tab:green"}


@dataclass
class RunData:
    """One recorded flight, as arrays."""

    run_dir: Path
    config: dict
    topics: dict[str, dict[str, np.ndarray]]
    recovered: bool  # the log was unfinished (a killed flight): read up to its last complete chunk
    health: LogHealth | None = None  # what reading the log found: chunks read and skipped, bytes salvaged

    @property
    def name(self) -> str:
        return self.run_dir.name

    @property
    def dt(self) -> float:
        return float(self.config.get("runtime", {}).get("dt_s", 0.005))


def load_run(run_dir: str | Path) -> RunData:
    """Read a run folder; an unfinished MCAP (killed flight) is recovered up to its last chunk, a corrupt chunk is
    skipped and counted (``health``).  ``FileNotFoundError`` / ``ValueError``: one line naming the file."""
    from vitlctl.records.reader import run_folder_problem

    run_dir = Path(run_dir)
    problem = run_folder_problem(run_dir)
    if problem is not None:
        raise FileNotFoundError(problem)
    mcap = run_dir / "flight.mcap"
    cfg_path = run_dir / "config.yaml"
    config = yaml.safe_load(cfg_path.read_text()) if cfg_path.is_file() else {}
    topics, health = read_log_arrays(mcap, recover=True)  # one pass, finished or not
    return RunData(run_dir, config, topics, not health.finished, health)


def run_metrics(run: RunData) -> dict:
    """The evaluation table recomputed from the log."""
    t = run.topics
    missing = [k for k in ("truth", "estimate", "desired", "command") if k not in t]
    if missing:
        raise ValueError(f"{run.run_dir}: the log has no {', '.join(missing)} topic")
    return evaluate(align(t["truth"], t["estimate"], t["desired"], t["command"], run.dt))


def fixes_in_body(run: RunData) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
    """Vision fixes mapped to the body: capture times, p_SB and R_SB (the 'measurement' series)."""
    fix = run.topics.get("fix")
    if fix is None or len(fix["t"]) == 0:
        return None
    cam = run.config.get("renderer", {}).get("camera", {})
    r_bc = camera_rotation_forward(float(cam.get("pitch_down_deg", 0.0)))
    p_bc = np.asarray(cam.get("position_in_body_m", [0.0, 0.0, 0.0]), dtype=float)
    r_sb = np.einsum("nij,kj->nik", fix["R"], r_bc)  # R_SC R_BC^T
    p_sb = fix["p"] - np.einsum("nij,j->ni", r_sb, p_bc)
    order = np.argsort(fix["t"])
    return fix["t"][order], p_sb[order], r_sb[order]


def _save(fig, path: Path) -> Path:
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plot_histories(run: RunData, out: Path) -> list[Path]:
    """Position, velocity and attitude (roll, pitch, yaw) time histories, as in the paper's figures."""
    tr, es, de, co = (run.topics[k] for k in ("truth", "estimate", "desired", "command"))
    meas = fixes_in_body(run)
    paths = []
    labels = ("x", "y", "z")
    fig, axes = plt.subplots(3, 1, figsize=(9, 7), sharex=True)
    for i, ax in enumerate(axes):
        ax.plot(de["t"], de["x"][:, i], color=COLORS["desired"], lw=1.2, label="desired")
        ax.plot(tr["t"], tr["x"][:, i], color=COLORS["truth"], lw=1.2, label="truth")
        ax.plot(es["t"], es["x"][:, i], color=COLORS["estimate"], lw=0.9, label="estimate")
        if meas is not None:
            ax.plot(meas[0], meas[1][:, i], ".", color=COLORS["measurement"], ms=2.5, label="measurement")
        ax.set_ylabel(f"{labels[i]} [m]")
        ax.grid(alpha=0.3)
    axes[0].legend(loc="upper right", ncol=4, fontsize=8)
    axes[-1].set_xlabel("t [s]")
    fig.suptitle(f"Position ({run.name})")
    paths.append(_save(fig, out / "position.png"))

    fig, axes = plt.subplots(3, 1, figsize=(9, 7), sharex=True)
    for i, ax in enumerate(axes):
        ax.plot(de["t"], de["v"][:, i], color=COLORS["desired"], lw=1.2, label="desired")
        ax.plot(tr["t"], tr["v"][:, i], color=COLORS["truth"], lw=1.2, label="truth")
        ax.plot(es["t"], es["v"][:, i], color=COLORS["estimate"], lw=0.9, label="estimate")
        ax.set_ylabel(f"v{labels[i]} [m/s]")
        ax.grid(alpha=0.3)
    axes[0].legend(loc="upper right", ncol=3, fontsize=8)
    axes[-1].set_xlabel("t [s]")
    fig.suptitle(f"Velocity ({run.name})")
    paths.append(_save(fig, out / "velocity.png"))

    names = ("roll", "pitch", "yaw")
    rpy = {k: np.rad2deg(so3.rpy_batch(v)) for k, v in (("truth", tr["R"]), ("estimate", es["R"]), ("desired", co["R_c"]))}
    fig, axes = plt.subplots(3, 1, figsize=(9, 7), sharex=True)
    for i, ax in enumerate(axes):
        ax.plot(co["t"], rpy["desired"][:, i], color=COLORS["desired"], lw=1.2, label="desired")
        ax.plot(tr["t"], rpy["truth"][:, i], color=COLORS["truth"], lw=1.2, label="truth")
        ax.plot(es["t"], rpy["estimate"][:, i], color=COLORS["estimate"], lw=0.9, label="estimate")
        if meas is not None:
            ax.plot(meas[0], np.rad2deg(so3.rpy_batch(meas[2]))[:, i], ".", color=COLORS["measurement"], ms=2.5,
                    label="measurement")
        ax.set_ylabel(f"{names[i]} [deg]")
        ax.grid(alpha=0.3)
    axes[0].legend(loc="upper right", ncol=4, fontsize=8)
    axes[-1].set_xlabel("t [s]")
    fig.suptitle(f"Attitude ({run.name})")
    paths.append(_save(fig, out / "attitude.png"))
    return paths


def ship_outline() -> list[np.ndarray]:
    """Closed polylines (N, 3) of the procedural ship's solid faces in S, for the trajectory views."""
    from vitlctl.scene.ship import build_ship

    lines = []
    for part in build_ship().parts:
        if part.decal:
            continue
        for poly in part.polygons:
            lines.append(np.vstack([poly, poly[:1]]))
    return lines


def plot_trajectory_views(run: RunData, out: Path) -> list[Path]:
    """3D view of the trajectory over the ship, and top and side views."""
    tr, es, de = (run.topics[k] for k in ("truth", "estimate", "desired"))
    ship = ship_outline()
    fig = plt.figure(figsize=(9, 6))
    ax = fig.add_subplot(projection="3d")
    if ship:  # one artist for the ~400 outlines (one plot() each took most of the report's time)
        from mpl_toolkits.mplot3d.art3d import Line3DCollection

        ax.add_collection3d(Line3DCollection(ship, colors="0.55", linewidths=0.8))
        pts = np.vstack(ship)
        ax.auto_scale_xyz(pts[:, 0], pts[:, 1], pts[:, 2])
    for key, d in (("desired", de), ("truth", tr), ("estimate", es)):
        ax.plot(d["x"][:, 0], d["x"][:, 1], d["x"][:, 2], color=COLORS[key], lw=1.2, label=key)
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_zlabel("z [m]")
    ax.legend(fontsize=8)
    ax.set_title(f"Trajectory over the ship ({run.name})")
    paths = [_save(fig, out / "trajectory_3d.png")]

    fig, (top, side) = plt.subplots(2, 1, figsize=(9, 7))
    if ship:
        from matplotlib.collections import LineCollection

        top.add_collection(LineCollection([line[:, [0, 1]] for line in ship], colors="0.6", linewidths=0.7))
        side.add_collection(LineCollection([line[:, [0, 2]] for line in ship], colors="0.6", linewidths=0.7))
    for key, d in (("desired", de), ("truth", tr), ("estimate", es)):
        top.plot(d["x"][:, 0], d["x"][:, 1], color=COLORS[key], lw=1.2, label=key)
        side.plot(d["x"][:, 0], d["x"][:, 2], color=COLORS[key], lw=1.2, label=key)
    top.set_aspect("equal", adjustable="datalim")
    top.set_xlabel("x [m]")
    top.set_ylabel("y [m]")
    top.set_title("top view")
    side.set_aspect("equal", adjustable="datalim")
    side.set_xlabel("x [m]")
    side.set_ylabel("z [m]")
    side.set_title("side view")
    top.legend(fontsize=8)
    for a in (top, side):
        a.grid(alpha=0.3)
    paths.append(_save(fig, out / "trajectory_views.png"))
    return paths


def timing_figures(run: RunData, out: Path) -> tuple[list[Path], dict]:
    """Delay (capture -> arrival at the filter) and vision-rate histograms; returns their figures."""
    fix = run.topics.get("fix")
    if fix is None or len(fix["t"]) < 2:
        return [], {}
    delay = fix["t_arrival"] - fix["t"]
    arrivals = np.sort(fix["t_arrival"])
    gaps = np.diff(arrivals)
    rate = 1.0 / gaps[gaps > 0]
    fig, (a, b) = plt.subplots(1, 2, figsize=(10, 3.8))
    a.hist(delay, bins=40, color="tab:purple")
    a.set_xlabel("delay, capture to filter [s]")
    a.set_ylabel("fixes")
    b.hist(rate, bins=40, color="tab:orange")
    b.set_xlabel("instantaneous vision rate [Hz]")
    fig.suptitle(f"Vision timing ({run.name})")
    figs = {
        "fixes": int(len(delay)),
        "delay_mean_s": float(delay.mean()),
        "delay_p95_s": float(np.percentile(delay, 95)),
        "vision_rate_hz": float((len(arrivals) - 1) / (arrivals[-1] - arrivals[0])),
        "out_of_order": int(np.sum(np.diff(fix["t"]) < 0)),
    }
    return [_save(fig, out / "vision_timing.png")], figs


def consistency_figure(run: RunData, out: Path) -> list[Path]:
    """Innovation (NIS) per fix and NEES over time, when the estimator logged them."""
    diag = run.topics.get("dkf")
    if diag is None or "nis" not in diag:
        return []
    fig, (a, b) = plt.subplots(2, 1, figsize=(9, 5), sharex=True)
    a.plot(diag["t"], diag["nis"], ".", ms=3)
    a.set_ylabel("NIS")
    a.grid(alpha=0.3)
    if "estimate_cov" in run.topics:
        t_n, nees = nees_series(run.topics["truth"], run.topics["estimate"], run.topics["estimate_cov"], run.dt)
        b.semilogy(t_n, nees, lw=0.8, label="NEES (pose + velocity, 9 dof)")
        b.axhline(9.0, color="k", lw=0.8, ls="--", label="expected (9)")
        b.set_ylabel("NEES")
        b.legend(fontsize=8)
    b.set_xlabel("t [s]")
    b.grid(alpha=0.3)
    fig.suptitle(f"Filter consistency ({run.name})")
    return [_save(fig, out / "consistency.png")]


def make_report(run_dir: str | Path) -> dict:
    """Write every figure into RUN_DIR/report/ and report.json; returns the metrics and file list."""
    run = load_run(run_dir)
    out = run.run_dir / "report"
    out.mkdir(exist_ok=True)
    metrics = run_metrics(run)
    files = plot_histories(run, out) + plot_trajectory_views(run, out)
    timing_files, timing = timing_figures(run, out)
    files += timing_files + consistency_figure(run, out)
    result = {"run": str(run.run_dir), "recovered": run.recovered, "metrics": metrics, "timing": timing,
              "figures": [str(p) for p in files], "log": run.health.as_json() if run.health else None,
              "log_damage": run.health.line() if run.health and run.health.damaged else None}
    (out / "report.json").write_text(json.dumps(result, indent=2))
    return result


def compare(run_dirs: list[str | Path], out: Path | None = None) -> dict:
    """Side-by-side metrics of several runs, and an overlay of their position errors."""
    runs = [load_run(d) for d in run_dirs]
    rows = []
    fig, ax = plt.subplots(figsize=(9, 4))
    for run in runs:
        m = run_metrics(run)
        rows.append({"run": str(run.run_dir), "metrics": m})
        tr, es = run.topics["truth"], run.topics["estimate"]
        h = align(tr, es, run.topics["desired"], run.topics["command"], run.dt)
        ax.plot(h.t, np.linalg.norm(h.x_est - h.x, axis=1), lw=0.9, label=f"{run.name} estimation")
    ax.set_xlabel("t [s]")
    ax.set_ylabel("position error [m]")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    out = out or Path(runs[0].run_dir).parent / "comparison"
    out.mkdir(parents=True, exist_ok=True)
    _save(fig, out / "position_error.png")
    result = {"runs": rows, "figure": str(out / "position_error.png")}
    (out / "comparison.json").write_text(json.dumps(result, indent=2))
    return result
