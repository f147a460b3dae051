"""The paper's evaluation table from a flight's histories (in memory or read from MCAP)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from rich.console import Console
from rich.table import Table

from vitlctl.core import so3
from vitlctl.core.metrics import pose_twist_table
from vitlctl.nodes.controller import DISARMED_PHASES

# Table II of the paper (MAE), for the printed comparison.
PAPER_MAE = {
    "estimation": {"position": 0.066, "velocity": 0.032, "attitude_deg": 2.13},
    "control": {"position": 0.089, "velocity": 0.062, "attitude_deg": 4.00},
}
UNITS = {"position": "m", "velocity": "m/s", "attitude_deg": "deg"}


@dataclass
class Histories:
    """Time-aligned arrays of one flight, restricted to the mission window."""

    t: np.ndarray
    x: np.ndarray
    v: np.ndarray
    R: np.ndarray
    x_est: np.ndarray
    v_est: np.ndarray
    R_est: np.ndarray
    x_des: np.ndarray
    v_des: np.ndarray
    R_des: np.ndarray


def _index(t: np.ndarray, dt: float) -> np.ndarray:
    return np.round(np.asarray(t) / dt).astype(np.int64)


def align(truth: dict, estimate: dict, desired: dict, command: dict, dt: float) -> Histories:
    """Join the four topics on their tick index and keep the armed mission window.

    Each argument is ``{field: array}`` for one topic (as ``records.read_topics``
    returns, or as the in-memory collector builds).
    """
    keys = [_index(d["t"], dt) for d in (truth, estimate, desired, command)]
    common = keys[0]
    for k in keys[1:]:
        common = np.intersect1d(common, k)
    sel = [np.searchsorted(k, common) for k in keys]
    tr, es, de, co = (
        {f: np.asarray(v)[s] for f, v in d.items()} for d, s in zip((truth, estimate, desired, command), sel)
    )
    active = ~np.isin(de["phase"].astype(str), DISARMED_PHASES)
    if not np.any(active):
        raise ValueError("the flight has no armed mission phase to evaluate")
    return Histories(
        t=tr["t"][active],
        x=tr["x"][active],
        v=tr["v"][active],
        R=tr["R"][active],
        x_est=es["x"][active],
        v_est=es["v"][active],
        R_est=es["R"][active],
        x_des=de["x"][active],
        v_des=de["v"][active],
        R_des=co["R_c"][active],
    )


def evaluate(h: Histories) -> dict:
    """``{"estimation": {...}, "control": {...}}`` with MSE/RMSE/MAE per quantity."""
    return {
        "estimation": pose_twist_table(h.x_est, h.v_est, h.R_est, h.x, h.v, h.R),
        "control": pose_twist_table(h.x_des, h.v_des, h.R_des, h.x, h.v, h.R),
    }


def print_table(metrics: dict, console: Console | None = None, title: str = "Evaluation") -> None:
    console = console or Console()
    table = Table(title=title)
    for col in ("", "quantity", "MSE", "RMSE", "MAE", "paper MAE"):
        table.add_column(col, justify="right" if col not in ("", "quantity") else "left")
    for part in ("estimation", "control"):
        for q in ("position", "velocity", "attitude_deg"):
            s = metrics[part][q]
            name = q.replace("_deg", "")
            table.add_row(
                part if q == "position" else "",
                f"{name} ({UNITS[q]})",
                f"{s['mse']:.5f}",
                f"{s['rmse']:.4f}",
                f"{s['mae']:.4f}",
                f"{PAPER_MAE[part][q]:.3f}",
            )
    console.print(table)


def nees_series(truth: dict, estimate: dict, cov: dict, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """NEES of the pose-and-velocity block (9 dof) at each covariance sample: ``(t, nees)``.

    Error convention of the filter: ``R_true = R_est exp(dtheta)``, ``dx = x - x_est``,
    ``dv = v - v_est``; the accelerometer bias is left out because the truth
    topic does not carry the IMU's bias.
    """
    kt, ke, kc = (_index(d["t"], dt) for d in (truth, estimate, cov))
    common = np.intersect1d(np.intersect1d(kt, ke), kc)
    it, ie, ic = (np.searchsorted(k, common) for k in (kt, ke, kc))
    r_true = np.asarray(truth["R"])[it]
    r_est = np.asarray(estimate["R"])[ie]
    rel = np.einsum("nji,njk->nik", r_est, r_true)
    dtheta = np.stack([so3.log(np.ascontiguousarray(m)) for m in rel])
    err = np.concatenate(
        [dtheta, np.asarray(truth["x"])[it] - np.asarray(estimate["x"])[ie],
         np.asarray(truth["v"])[it] - np.asarray(estimate["v"])[ie]], axis=1
    )
    p9 = np.asarray(cov["P"])[ic][:, :9, :9]
    nees = np.einsum("ni,ni->n", err, np.linalg.solve(p9, err[..., None])[..., 0])
    return np.asarray(truth["t"])[it], nees


def effective_samples(x: np.ndarray) -> float:
    """Independent samples a time series is worth: ``K / (1 + 2 sum rho_k)``.

    ``rho_k`` is the sample autocorrelation at lag k, summed over Geyer's initial
    positive sequence (pairs of lags while their sum stays positive), the usual
    estimate of the integrated autocorrelation time.
    """
    x = np.asarray(x, dtype=float)
    k = len(x)
    if k < 4:
        return float(k)
    d = x - x.mean()
    var = float(d @ d) / k
    if var <= 0.0:
        return float(k)
    f = np.fft.rfft(d, n=2 * k)
    acf = np.fft.irfft(f * np.conj(f))[:k] / (k * var)
    tau = 1.0
    for lag in range(1, k - 1, 2):
        pair = acf[lag] + acf[lag + 1]
        if pair <= 0.0:
            break
        tau += 2.0 * pair
    return float(max(1.0, min(k, k / tau)))


def _chi2_mean_bounds(dof_total: float, n: float, level: float) -> list[float]:
    from scipy.stats import chi2

    a = 0.5 * (1.0 - level)
    return [float(chi2.ppf(a, dof_total) / n), float(chi2.ppf(1.0 - a, dof_total) / n)]


def consistency_of(nees: np.ndarray, dof: int = 9, level: float = 0.95) -> dict:
    """Time-averaged NEES of one flight and its bounds, with the samples' autocorrelation accounted for.

    A flight's 2,000 NEES samples are far from independent (the error changes
    slowly), so the bounds are those of the mean of ``effective_samples`` chi2(dof)
    draws, not of 2,000.
    """
    nees = np.asarray(nees, dtype=float)
    k_eff = effective_samples(nees)
    lo, hi = _chi2_mean_bounds(k_eff * dof, k_eff, level)
    mean = float(np.mean(nees))
    return {"nees_mean": mean, "nees_bounds95": [lo, hi], "dof": dof, "samples": int(len(nees)),
            "effective_samples": k_eff, "consistent": bool(lo <= mean <= hi)}


def consistency(truth: dict, estimate: dict, cov: dict, dt: float) -> dict:
    """``consistency_of`` the flight's 9-dof NEES series."""
    _, nees = nees_series(truth, estimate, cov, dt)
    return consistency_of(nees)


INDEPENDENT_RUNS_CORRELATION = 0.1
"""Mean pairwise correlation of the runs' NEES series below which the runs count as independent."""


def batch_mean_interval(x: np.ndarray, batches: int = 20, level: float = 0.95) -> tuple[float, float, float]:
    """``(mean, lo, hi)``: the mean of a correlated series and its confidence interval by batch means.

    The series is cut into ``batches`` consecutive batches; their means are
    nearly independent when a batch is much longer than the correlation time,
    so the interval is Student's t on them.  Whatever makes the series wander
    (its autocorrelation, and for an average over runs any correlation between
    the runs) widens it, as it should.
    """
    from scipy.stats import t as student_t

    x = np.asarray(x, dtype=float)
    b = max(2, min(batches, len(x) // 2))
    means = np.array([c.mean() for c in np.array_split(x, b)])
    half = float(student_t.ppf(0.5 + 0.5 * level, b - 1) * means.std(ddof=1) / np.sqrt(b))
    m = float(x.mean())
    return m, m - half, m + half


def monte_carlo_nees(runs: list[tuple[np.ndarray, np.ndarray]], dof: int = 9, level: float = 0.95,
                     dt: float = 0.005) -> dict:
    """Monte-Carlo consistency of a filter over N runs of the same scenario (different seeds).

    * Bar-Shalom's per-time test: at each time every run covers, the average
      NEES across the runs (ANEES) of a consistent filter is chi2(N dof) / N when
      the runs are independent; ``inside_fraction`` is the share of times inside
      that two-sided ``level`` band, ``band_ok`` whether it is at least ``level``
      less its sampling spread (``1.645 sqrt(level (1 - level) / K)``, K the
      effective number of independent times of the ANEES series).
    * The time average of the ANEES against ``dof``, with its ``level``
      confidence interval by batch means (``batch_mean_interval``), which counts
      the series' autocorrelation and any correlation between the runs
      (``mean_ok``): it also flags a bias of a few per cent.
    * The verdict ``consistent`` is the per-time band test where the runs are
      independent, as it assumes, and the batch-means test where they are not:
      runs that share more than their noise (the same path past the same
      network errors) have NEES series that correlate with each other
      (``cross_run_correlation``, the mean over pairs; above
      ``INDEPENDENT_RUNS_CORRELATION`` they count as correlated), and the
      per-time band of independent runs is then too narrow for them.
    """
    if len(runs) < 2:
        raise ValueError("a Monte-Carlo NEES test needs at least 2 runs")
    keys = [np.round(np.asarray(t) / dt).astype(np.int64) for t, _ in runs]
    common = keys[0]
    for k in keys[1:]:
        common = np.intersect1d(common, k)
    if common.size < 4:
        raise ValueError("the runs share too few covariance times")
    stack = np.stack([np.asarray(v)[np.searchsorted(k, common)] for k, (_, v) in zip(keys, runs)])
    n = stack.shape[0]
    anees = stack.mean(axis=0)
    band = _chi2_mean_bounds(n * dof, n, level)
    inside = float(np.mean((anees >= band[0]) & (anees <= band[1])))
    k_eff = effective_samples(anees)
    need = float(level - 1.645 * np.sqrt(level * (1.0 - level) / k_eff))
    mean, lo, hi = batch_mean_interval(anees, level=level)
    corr = np.corrcoef(stack)
    cross = float((corr.sum() - n) / (n * (n - 1)))
    independent = cross < INDEPENDENT_RUNS_CORRELATION
    band_ok = inside >= need
    mean_ok = lo <= dof <= hi
    return {
        "runs": int(n), "dof": dof, "times": int(common.size), "t_s": [float(common[0] * dt), float(common[-1] * dt)],
        "consistent": bool(band_ok if independent else mean_ok),
        "test": "per-time band (independent runs)" if independent else "batch-means interval (correlated runs)",
        "anees_mean": mean, "anees_interval": [lo, hi], "mean_ok": bool(mean_ok),
        "band_per_time": band, "inside_fraction": inside, "inside_fraction_needed": need, "band_ok": bool(band_ok),
        "effective_samples": k_eff, "cross_run_correlation": cross,
        "anees_median": float(np.median(anees)), "anees_p90": float(np.percentile(anees, 90)),
    }
