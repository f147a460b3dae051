"""What the GUI shows, as series: built live from the flight's messages or at once from its log.  Pure.

``Telemetry.ingest(topic, msg, t_arrival)`` takes messages one by one (live);
``Telemetry.from_topics(arrays)`` takes ``vitlctl.records.read_topics`` output
(replay).  Both keep the same decimated series, so live and replay draw
the same thing (tests/test_gui.py checks they agree).  ``snapshot(t)`` is
everything shown at time ``t``: each topic's last sample seen by then
(vision fixes and filter outcomes by their arrival, not their capture).

Poses are in the ship frame S; quaternions are scalar-first (w, x, y, z),
as in ``vitlctl.frames`` and viser.  Fixes are camera poses; they are shown
as the body pose they imply, ``T_SB = T_SC * T_BC^-1``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from vitlctl.core import so3
from vitlctl.frames import Pose
from vitlctl.gui.timeline import count_until, window
from vitlctl.nodes.controller import DISARMED_PHASES
from vitlctl.render.export import rotmat_to_quat

# Column layouts of the series (seen time is kept apart).
POSE_X, POSE_V, POSE_Q, POSE_RPY = slice(0, 3), slice(3, 6), slice(6, 10), slice(10, 13)
POSE_WIDTH = 13
DES_X, DES_V, DES_PHASE = slice(0, 3), slice(3, 6), 6
DES_WIDTH = 7
CMD_ROTOR, CMD_Q, CMD_RPY, CMD_THRUST, CMD_ARMED = slice(0, 4), slice(4, 8), slice(8, 11), 11, 12
CMD_WIDTH = 13
FIX_T, FIX_X, FIX_Q, FIX_RPY = 0, slice(1, 4), slice(4, 8), slice(8, 11)
FIX_WIDTH = 11
DKF_T, DKF_NIS, DKF_STATUS = 0, 1, 2
DKF_WIDTH = 3
DKF_STATUSES = ("applied", "rejected", "deferred", "init")

VISION_WINDOW_S = 5.0  # vision rate, delay and mean NIS are over the last this many seconds
PLOT_POINTS = 400  # most points per plotted series


class Series:
    """Append-only table of float rows with their seen times; grows by doubling."""

    def __init__(self, width: int, capacity: int = 1024):
        self.width = width
        self._t = np.empty(capacity)
        self._v = np.empty((capacity, width))
        self.n = 0

    @property
    def t(self) -> np.ndarray:
        return self._t[: self.n]

    @property
    def v(self) -> np.ndarray:
        return self._v[: self.n]

    def _grow(self, need: int) -> None:
        cap = len(self._t)
        if need <= cap:
            return
        while cap < need:
            cap *= 2
        t, v = np.empty(cap), np.empty((cap, self.width))
        t[: self.n], v[: self.n] = self._t[: self.n], self._v[: self.n]
        self._t, self._v = t, v

    def append(self, t: float, row: np.ndarray) -> None:
        self._grow(self.n + 1)
        self._t[self.n] = t
        self._v[self.n] = row
        self.n += 1

    def extend(self, t: np.ndarray, rows: np.ndarray) -> None:
        k = len(t)
        self._grow(self.n + k)
        self._t[self.n : self.n + k] = t
        self._v[self.n : self.n + k] = rows
        self.n += k


def pose_rows(x: np.ndarray, v: np.ndarray, R: np.ndarray) -> np.ndarray:
    """(N, POSE_WIDTH) rows from positions, velocities and (N, 3, 3) rotations."""
    R = np.asarray(R, float).reshape(-1, 3, 3)
    return np.hstack(
        [np.asarray(x, float).reshape(-1, 3), np.asarray(v, float).reshape(-1, 3), rotmat_to_quat(R), so3.rpy_batch(R)]
    )


def fixes_to_body(p_SC: np.ndarray, R_SC: np.ndarray, T_BC: Pose) -> tuple[np.ndarray, np.ndarray]:
    """Camera fixes -> the body poses they imply: ``R_SB = R_SC R_BC^T``, ``p_SB = p_SC - R_SB p_BC``."""
    R_SB = np.einsum("nij,kj->nik", np.asarray(R_SC, float).reshape(-1, 3, 3), T_BC.R)
    p_SB = np.asarray(p_SC, float).reshape(-1, 3) - np.einsum("nij,j->ni", R_SB, T_BC.p)
    return p_SB, R_SB


def fix_rows(t: np.ndarray, p_SC: np.ndarray, R_SC: np.ndarray, T_BC: Pose) -> np.ndarray:
    p_SB, R_SB = fixes_to_body(p_SC, R_SC, T_BC)
    return np.hstack([np.asarray(t, float).reshape(-1, 1), p_SB, rotmat_to_quat(R_SB), so3.rpy_batch(R_SB)])


def decimation_keep(t: np.ndarray, rate_hz: float, last_key: float = -np.inf) -> np.ndarray:
    """Mask of the samples kept at ``rate_hz``: the first of each 1/rate bin (sorted times)."""
    keys = np.floor(np.asarray(t, float) * rate_hz + 1e-6)
    prev = np.concatenate([[last_key], keys[:-1]])
    return keys > prev


@dataclass(frozen=True)
class PoseView:
    x: np.ndarray
    v: np.ndarray
    quat: np.ndarray  # (w, x, y, z) of R_SB


@dataclass(frozen=True)
class Errors:
    """Norm errors of one pair of series (estimate or desired against truth)."""

    position_m: float
    velocity_mps: float
    attitude_deg: float


@dataclass(frozen=True)
class Snapshot:
    """Everything the scene and the live panel show at time ``t``."""

    t: float
    phase: str
    truth: PoseView | None
    estimate: PoseView | None
    desired_x: np.ndarray | None
    rotor_cmd_rad_s: np.ndarray | None
    thrust_n: float
    armed: bool
    estimation_error: Errors | None
    control_error: Errors | None
    fixes_seen: int
    vision_rate_hz: float
    vision_delay_s: float
    nis_last: float
    nis_mean: float
    fixes_applied: int
    fixes_rejected: int
    last_rejection: str
    events: tuple[tuple[float, str, str], ...] = field(default_factory=tuple)
    failsafe: str = "watching"  # the failsafe's state: watching, or what fired, when, and what it does


def failsafe_state(events) -> str:
    """The failsafe's state from the flight's events so far (pure): ``watching`` until one fires."""
    fired = [(t, k, d) for t, k, d in events if k.startswith("failsafe_") and k != "failsafe_landing"]
    if not fired:
        return "watching"
    t, kind, detail = fired[0]
    backup = any(k == "backup_source" for _t, k, _d in events)
    action = detail.rpartition(": ")[2] if ": " in detail else "landing"
    return f"{kind.removeprefix('failsafe_')} at {t:.1f} s: {action}" + (" (on motion capture)" if backup else "")


@dataclass(frozen=True)
class PlotData:
    """One quantity's plot over the window: x (time) and per axis the series by name."""

    quantity: str
    unit: str
    axes: tuple[str, str, str]
    t: np.ndarray
    series: tuple[dict[str, np.ndarray], dict[str, np.ndarray], dict[str, np.ndarray]]


def _quat_angle_deg(qa: np.ndarray, qb: np.ndarray) -> np.ndarray:
    """Rotation angle between unit quaternions, ||log(Ra^T Rb)|| [deg]."""
    dot = np.abs(np.sum(np.atleast_2d(qa) * np.atleast_2d(qb), axis=1))
    return np.rad2deg(2.0 * np.arccos(np.clip(dot, 0.0, 1.0)))


class Telemetry:
    """The flight's series as the GUI keeps them (see module doc)."""

    def __init__(self, T_BC: Pose, history_rate_hz: float = 50.0):
        self.T_BC = T_BC
        self.rate_hz = float(history_rate_hz)
        self.truth = Series(POSE_WIDTH)
        self.estimate = Series(POSE_WIDTH)
        self.desired = Series(DES_WIDTH)
        self.command = Series(CMD_WIDTH)
        self.fix = Series(FIX_WIDTH, 256)
        self.dkf = Series(DKF_WIDTH, 256)
        self.rejections: list[str] = []  # reason of each rejected fix, in order
        self.reject_t: list[float] = []
        self.events: list[tuple[float, str, str]] = []
        self.phases: list[str] = []
        self._phase_code: dict[str, int] = {}
        self._last_key = {"truth": -np.inf, "estimate": -np.inf, "desired": -np.inf, "command": -np.inf}

    # ------------------------------------------------------------------ building

    def _code(self, phase: str) -> int:
        code = self._phase_code.get(phase)
        if code is None:
            code = self._phase_code[phase] = len(self.phases)
            self.phases.append(phase)
        return code

    def _keep(self, topic: str, t: float) -> bool:
        key = np.floor(t * self.rate_hz + 1e-6)
        if key > self._last_key[topic]:
            self._last_key[topic] = key
            return True
        return False

    def ingest(self, topic: str, msg, t_arrival: float) -> None:
        """One message from the flight's bus (a tap's arguments)."""
        if topic in ("truth", "estimate"):
            if self._keep(topic, msg.t):
                getattr(self, topic).append(msg.t, pose_rows(msg.x, msg.v, msg.R)[0])
        elif topic == "desired":
            if self._keep(topic, msg.t):
                row = np.empty(DES_WIDTH)
                row[DES_X], row[DES_V], row[DES_PHASE] = msg.x, msg.v, self._code(msg.phase)
                self.desired.append(msg.t, row)
        elif topic == "command":
            if self._keep(topic, msg.t):
                self.command.append(msg.t, self._command_rows(msg.rotor_speed_cmd, msg.R_c, msg.thrust, msg.armed)[0])
        elif topic == "fix":
            self.fix.append(t_arrival, fix_rows([msg.t], msg.p, msg.R, self.T_BC)[0])
        elif topic == "dkf":
            self._add_outcomes([t_arrival], [msg.t], [msg.nis], [msg.status], [msg.reason])
        elif topic == "events":
            self.events.append((float(t_arrival), str(msg.kind), str(msg.detail)))

    @staticmethod
    def _command_rows(rotor, R_c, thrust, armed) -> np.ndarray:
        R_c = np.asarray(R_c, float).reshape(-1, 3, 3)
        n = len(R_c)
        return np.hstack(
            [
                np.asarray(rotor, float).reshape(n, 4),
                rotmat_to_quat(R_c),
                so3.rpy_batch(R_c),
                np.asarray(thrust, float).reshape(n, 1),
                np.asarray(armed, float).reshape(n, 1),
            ]
        )

    def _add_outcomes(self, t_seen, t_cap, nis, status, reason) -> None:
        codes = [DKF_STATUSES.index(s) if s in DKF_STATUSES else len(DKF_STATUSES) for s in status]
        nis = np.array([np.nan if v is None else v for v in nis], float)
        self.dkf.extend(np.asarray(t_seen, float), np.column_stack([np.asarray(t_cap, float), nis, codes]))
        for ts, s, r in zip(t_seen, status, reason):
            if s == "rejected":
                self.reject_t.append(float(ts))
                self.rejections.append(str(r))

    @staticmethod
    def from_topics(topics: dict[str, dict[str, np.ndarray]], T_BC: Pose, history_rate_hz: float = 50.0) -> "Telemetry":
        """The series of a recorded flight (``read_topics`` / ``load_run(...).topics``)."""
        tel = Telemetry(T_BC, history_rate_hz)
        rate = tel.rate_hz
        for name in ("truth", "estimate"):
            d = topics.get(name)
            if d is not None and len(d["t"]):
                keep = decimation_keep(d["t"], rate)
                getattr(tel, name).extend(d["t"][keep], pose_rows(d["x"][keep], d["v"][keep], d["R"][keep]))
        d = topics.get("desired")
        if d is not None and len(d["t"]):
            keep = decimation_keep(d["t"], rate)
            codes = np.array([tel._code(str(p)) for p in d["phase"][keep]], float)
            tel.desired.extend(d["t"][keep], np.column_stack([d["x"][keep], d["v"][keep], codes]))
        d = topics.get("command")
        if d is not None and len(d["t"]):
            keep = decimation_keep(d["t"], rate)
            tel.command.extend(
                d["t"][keep],
                tel._command_rows(d["rotor_speed_cmd"][keep], d["R_c"][keep], d["thrust"][keep], d["armed"][keep]),
            )
        d = topics.get("fix")
        if d is not None and len(d["t"]):
            order = np.argsort(d["t_arrival"], kind="stable")
            tel.fix.extend(d["t_arrival"][order], fix_rows(d["t"][order], d["p"][order], d["R"][order], T_BC))
        d = topics.get("dkf")
        if d is not None and len(d["t"]):
            order = np.argsort(d["t_arrival"], kind="stable")
            tel._add_outcomes(
                d["t_arrival"][order],
                d["t"][order],
                d["nis"][order],
                list(d["status"][order]),
                list(d["reason"][order]),
            )
        d = topics.get("events")
        if d is not None:
            tel.events = [(float(a), str(k), str(x)) for a, k, x in zip(d["t_arrival"], d["kind"], d["detail"])]
        return tel

    # ------------------------------------------------------------------ reading

    @property
    def has_samples(self) -> bool:
        """Whether any pose has arrived (before that the GUI says there is no flight yet)."""
        return any(s.n for s in (self.truth, self.estimate, self.desired))

    @property
    def latest_t(self) -> float:
        """The newest time any pose series has reached (live: 'now')."""
        return max((s.t[-1] for s in (self.truth, self.estimate, self.desired) if s.n), default=0.0)

    @property
    def time_arrays(self) -> tuple[np.ndarray, ...]:
        return (self.truth.t, self.estimate.t, self.desired.t, self.command.t, self.fix.t)

    @staticmethod
    def _last(s: Series, t: float) -> np.ndarray | None:
        k = count_until(s.t, t)
        return s.v[k - 1] if k else None

    def snapshot(self, t: float) -> Snapshot:
        tr, es, de, co = (self._last(s, t) for s in (self.truth, self.estimate, self.desired, self.command))

        def pose(row):
            return None if row is None else PoseView(row[POSE_X], row[POSE_V], row[POSE_Q])

        phase = self.phases[int(de[DES_PHASE])] if de is not None else "-"
        est_err = ctrl_err = None
        if tr is not None and es is not None:
            est_err = Errors(
                float(np.linalg.norm(es[POSE_X] - tr[POSE_X])),
                float(np.linalg.norm(es[POSE_V] - tr[POSE_V])),
                float(_quat_angle_deg(es[POSE_Q], tr[POSE_Q])[0]),
            )
        if tr is not None and de is not None and co is not None:
            ctrl_err = Errors(
                float(np.linalg.norm(de[DES_X] - tr[POSE_X])),
                float(np.linalg.norm(de[DES_V] - tr[POSE_V])),
                float(_quat_angle_deg(co[CMD_Q], tr[POSE_Q])[0]),
            )
        n_fix = count_until(self.fix.t, t)
        recent = window(self.fix.t, t - VISION_WINDOW_S, t)
        arrivals = self.fix.t[recent]
        rate = (
            (len(arrivals) - 1) / (arrivals[-1] - arrivals[0])
            if len(arrivals) > 1 and arrivals[-1] > arrivals[0]
            else 0.0
        )
        delay = float(np.mean(arrivals - self.fix.v[recent, FIX_T])) if len(arrivals) else float("nan")
        n_dkf = count_until(self.dkf.t, t)
        status = self.dkf.v[:n_dkf, DKF_STATUS]
        nis = self.dkf.v[:n_dkf, DKF_NIS]
        recent_nis = nis[window(self.dkf.t[:n_dkf], t - VISION_WINDOW_S, t)]
        recent_nis = recent_nis[np.isfinite(recent_nis)]
        finite = nis[np.isfinite(nis)]
        n_rej = count_until(np.asarray(self.reject_t), t)
        n_ev = count_until(np.asarray([e[0] for e in self.events]), t) if self.events else 0
        return Snapshot(
            t=float(t),
            phase=phase,
            truth=pose(tr),
            estimate=pose(es),
            desired_x=None if de is None else de[DES_X],
            rotor_cmd_rad_s=None if co is None else co[CMD_ROTOR],
            thrust_n=float(co[CMD_THRUST]) if co is not None else 0.0,
            armed=bool(co[CMD_ARMED]) if co is not None else False,
            estimation_error=est_err,
            control_error=ctrl_err,
            fixes_seen=n_fix,
            vision_rate_hz=float(rate),
            vision_delay_s=delay,
            nis_last=float(finite[-1]) if len(finite) else float("nan"),
            nis_mean=float(np.mean(recent_nis)) if len(recent_nis) else float("nan"),
            fixes_applied=int(np.sum(status == DKF_STATUSES.index("applied"))),
            fixes_rejected=n_rej,
            last_rejection=self.rejections[n_rej - 1] if n_rej else "",
            events=tuple(self.events[max(0, n_ev - 5) : n_ev]),
            failsafe=failsafe_state(self.events[:n_ev]),
        )

    def trails(self, t: float, trail_s: float) -> dict[str, np.ndarray]:
        """(N, 3) positions of the desired, estimated and true paths over ``(t - trail_s, t]`` (0: all)."""
        t0 = -np.inf if trail_s <= 0 else t - trail_s
        out = {}
        for name, s, cols in (
            ("desired", self.desired, DES_X),
            ("estimate", self.estimate, POSE_X),
            ("truth", self.truth, POSE_X),
        ):
            out[name] = s.v[window(s.t, t0, t), cols]
        return out

    def fixes_until(self, t: float, trail_s: float) -> np.ndarray:
        """(M, 3) body positions of the fixes that arrived in ``(t - trail_s, t]`` (0: all)."""
        t0 = -np.inf if trail_s <= 0 else t - trail_s
        return self.fix.v[window(self.fix.t, t0, t), FIX_X]

    def _joined(self, t0: float, t1: float):
        """Indices into truth, estimate, desired and command of their common ticks in ``(t0, t1]``."""
        sl = [window(s.t, t0, t1) for s in (self.truth, self.estimate, self.desired, self.command)]
        keys = [
            np.round(s.t[w] * 1e4).astype(np.int64)
            for s, w in zip((self.truth, self.estimate, self.desired, self.command), sl)
        ]
        common = keys[0]
        for k in keys[1:]:
            common = np.intersect1d(common, k, assume_unique=True)
        return [w.start + np.searchsorted(k, common) for w, k in zip(sl, keys)]

    def running_mae(self, t: float) -> dict[str, Errors] | None:
        """Mean absolute errors over the armed part of the flight up to ``t`` (the paper's table, live)."""
        it, ie, idd, ic = self._joined(-np.inf, t)
        if len(it) == 0:
            return None
        phases = np.asarray(self.phases, dtype=object)[self.desired.v[idd, DES_PHASE].astype(int)]
        armed = ~np.isin(phases.astype(str), DISARMED_PHASES)
        if not armed.any():
            return None
        tr, es, de, co = (
            self.truth.v[it[armed]],
            self.estimate.v[ie[armed]],
            self.desired.v[idd[armed]],
            self.command.v[ic[armed]],
        )

        def mae(a_x, a_v, a_q):
            return Errors(
                float(np.mean(np.linalg.norm(a_x - tr[:, POSE_X], axis=1))),
                float(np.mean(np.linalg.norm(a_v - tr[:, POSE_V], axis=1))),
                float(np.mean(_quat_angle_deg(a_q, tr[:, POSE_Q]))),
            )

        return {
            "estimation": mae(es[:, POSE_X], es[:, POSE_V], es[:, POSE_Q]),
            "control": mae(de[:, DES_X], de[:, DES_V], co[:, CMD_Q]),
        }

    def plot(self, quantity: str, t: float, window_s: float, max_points: int = PLOT_POINTS) -> PlotData | None:
        """Desired / estimated / true (/ measured) series of ``quantity`` over ``(t - window_s, t]``.

        ``quantity``: position [m], velocity [m/s] or attitude (roll, pitch, yaw) [deg].
        Measured values are the last fix captured at or before each plotted time
        (a held value: the plot library takes no gaps); before the first fix they
        follow the estimate.
        """
        it, ie, idd, ic = self._joined(t - window_s, t)
        if len(it) < 2:
            return None
        stride = max(1, int(np.ceil(len(it) / max_points)))
        it, ie, idd, ic = it[::stride], ie[::stride], idd[::stride], ic[::stride]
        x = self.truth.t[it]
        tr, es, de, co = self.truth.v[it], self.estimate.v[ie], self.desired.v[idd], self.command.v[ic]
        n_fix = count_until(self.fix.t, t)
        cap = self.fix.v[:n_fix, FIX_T]
        order = np.argsort(cap, kind="stable")
        cap, fixes = cap[order], self.fix.v[:n_fix][order]
        held = np.searchsorted(cap, x, side="right") - 1
        if quantity == "position":
            unit, axes = "m", ("x", "y", "z")
            parts = {"desired": de[:, DES_X], "estimate": es[:, POSE_X], "truth": tr[:, POSE_X]}
            meas = fixes[:, FIX_X] if n_fix else None
            fallback = es[:, POSE_X]
        elif quantity == "velocity":
            unit, axes = "m/s", ("vx", "vy", "vz")
            parts = {"desired": de[:, DES_V], "estimate": es[:, POSE_V], "truth": tr[:, POSE_V]}
            meas = None
        elif quantity == "attitude":
            unit, axes = "deg", ("roll", "pitch", "yaw")
            parts = {
                "desired": np.rad2deg(co[:, CMD_RPY]),
                "estimate": np.rad2deg(es[:, POSE_RPY]),
                "truth": np.rad2deg(tr[:, POSE_RPY]),
            }
            meas = np.rad2deg(fixes[:, FIX_RPY]) if n_fix else None
            fallback = parts["estimate"]
        else:
            raise ValueError(f"plot: unknown quantity {quantity!r} (position, velocity, attitude)")
        if quantity != "velocity":
            measured = fallback.copy()
            if meas is not None:
                ok = held >= 0
                measured[ok] = meas[held[ok]]
            parts["measured"] = measured
        series = tuple({k: v[:, i] for k, v in parts.items()} for i in range(3))
        return PlotData(quantity, unit, axes, x, series)
