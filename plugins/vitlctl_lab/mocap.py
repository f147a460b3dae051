"""The lab's motion capture through libmotioncapture (``motioncapture``) and the ``mocap`` node that publishes it.

What the node publishes
-----------------------
``MocapPose(t, p, R)`` like ``hardware=mock``'s Vicon: ``T_WM``, the project's marker frame M in the world W, which
the consumers turn into the body's pose with ``vehicle.marker_offset_m``.  The capture system reports ``T_WO``, the
tracked object O as defined in its software; ``object_to_marker_*`` give ``T_MO`` and the driver publishes ``T_WM =
T_WO T_MO^-1`` (:func:`marker_pose`; the convention and why it is this one: ``vitlctl_lab.config_mocap``).

Sources
-------
Every ``type`` but ``recorded`` is ``motioncapture.connect(type, {...})`` (vicon, optitrack,
optitrack_closed_source, qualisys, vrpn, nokov: ``hostname``; mock: ``rigid_bodies`` = ``mock_bodies``), read by a
thread that waits in ``waitForNextFrame()`` (it releases the GIL) and takes ``rigidBodies[rigid_body]``.  The
connection is made in that thread too, but first tried in a child process (:func:`probe_connect`): libmotioncapture
1.1's ``connect`` holds the GIL, and Vicon's and OptiTrack's never return when no server answers (tried: 127.0.0.1
with none), which would hang the whole process; the child is killed after ``timeout_s`` and that is a one-line
error.  (Its cost: a Python start and one connection more, at start only.)
``recorded`` replays the ``/mocap`` topic of an MCAP flight log of this project (``vitlctl.records.read_log``):
each pose is delivered when its recorded arrival comes round again and stamped with its recorded capture time,
both shifted onto this host's clock (the recording's latency is kept; ``latency_s`` is not applied).

Timestamps
----------
libmotioncapture 1.1 gives no capture time: a live frame is stamped ``clock() - latency_s`` when
``waitForNextFrame()`` returns.  The node maps the host's monotonic clock onto the run's as the IMU node does: ``t0``
is the least ``monotonic() - t`` over its ticks, and a tick publishes the poses stamped at or before its ``t``.

Counted, logged, in ``summary()``: ``frames`` (frames of the stream: a live frame, a recorded message); ``poses``
(the body's poses queued); ``body_missing`` (frames, after the body first appeared, without it: the object was
disabled or lost) and ``nonfinite`` (frames where its position or rotation is not finite: Vicon reports an occluded
object as NaN; a zero quaternion too); ``gaps`` (intervals between frames' stamps over 1.5 periods of ``rate_hz``),
``frames_missed`` in them (``round(gap rate_hz) - 1`` each) and ``max_gap_s``; ``dropouts`` = ``body_missing +
nonfinite + frames_missed``, the expected frames that brought no pose; ``out_of_order`` (recorded: stamps not after
the one before, skipped); ``rate_hz`` measured over the stamps (gaps included) and ``jitter_s`` (the standard
deviation of the intervals between them that are no gap); ``bodies`` (the names of every body the stream carried);
``queue_drops``; ``error`` (why the reader stopped) and ``ended`` (a recording played to its end); the node adds
``published`` and ``before_start`` (poses stamped before the run's t = 0, not published).  A failure to start (connection, a body not in the stream,
a log without ``/mocap``) is one line (:class:`MocapError`).
"""

from __future__ import annotations

import logging
import math
import subprocess
import sys
import threading
import time
from collections import deque
from dataclasses import dataclass

import numpy as np

from vitlctl.config import ConfigError
from vitlctl.messages import MocapPose
from vitlctl_lab.config_mocap import MocapConfig
from vitlctl_lab.driver_node import DriverNode
from vitlctl_lab.imu_vn100 import _decade, _num

log = logging.getLogger(__name__)


class MocapError(ConfigError):
    """The motion capture could not be started (connection, body, log): one line naming what is wrong."""


@dataclass(frozen=True, slots=True)
class MarkerPose:
    """``T_WM`` of one frame, stamped on the host's monotonic clock (capture time)."""

    t_host: float
    p: np.ndarray  # p_WM [m]
    R: np.ndarray  # R_WM


def object_to_marker(cfg: MocapConfig) -> tuple[np.ndarray, np.ndarray]:
    """``(R_MO, p_MO)`` from the config's ``object_to_marker_rpy_deg`` [deg] (Z-Y-X) and ``_position_m`` [m]."""
    from vitlctl.core import so3

    roll, pitch, yaw = np.deg2rad(np.asarray(cfg.object_to_marker_rpy_deg, dtype=float))
    return so3.from_rpy(float(roll), float(pitch), float(yaw)), np.asarray(cfg.object_to_marker_position_m, float)


def marker_pose(p_wo: np.ndarray, R_wo: np.ndarray, R_mo: np.ndarray, p_mo: np.ndarray
                ) -> tuple[np.ndarray, np.ndarray]:
    """``(p_WM, R_WM)`` of ``T_WM = T_WO T_MO^-1`` from the tracked object's pose ``T_WO``.  Pure."""
    R_wm = R_wo @ R_mo.T
    return p_wo - R_wm @ p_mo, R_wm


_PROBE = """import sys, motioncapture
try:
    motioncapture.connect(sys.argv[1], {"hostname": sys.argv[2]})
except Exception as exc:
    print(exc, file=sys.stderr)
    sys.exit(1)
"""


def probe_connect(kind: str, hostname: str, timeout_s: float) -> str:
    """Try ``motioncapture.connect(kind, {"hostname": hostname})`` in a child process: ``""`` where it connects
    within ``timeout_s``, else why not, in words (the child is killed where it hangs)."""
    try:
        done = subprocess.run([sys.executable, "-c", _PROBE, kind, hostname], capture_output=True, text=True,
                              timeout=timeout_s)
    except subprocess.TimeoutExpired:
        return (f"no answer from {kind} at {hostname} within {timeout_s:g} s (libmotioncapture's connect did not "
                f"return: is the server running and reachable?)")
    if done.returncode == 0:
        return ""
    lines = [ln.strip() for ln in done.stderr.splitlines() if ln.strip()]
    return f"cannot connect to {kind} at {hostname}: {_reason(lines[-1] if lines else f'exit {done.returncode}')}"


def _reason(text: str) -> str:
    """The backend's error, with what it means where it is cryptic."""
    if text.startswith("Unknown motion capture type"):
        return f"{text} (this build of the motioncapture package has no such backend)"
    return text


class _Intervals:
    """The intervals between stamps: the gaps among them (over 1.5 periods), and the running mean and variance of
    the others (Welford).  Pure."""

    def __init__(self, rate_hz: float):
        self.period_s = 1.0 / rate_hz
        self.first = self.last = None
        self.intervals = self.n = 0  # intervals; those that are no gap
        self.mean = self.m2 = 0.0
        self.gaps = self.frames_missed = 0
        self.max_gap_s = 0.0

    def add(self, t: float) -> float:
        """Add a stamp (after the last one); the interval it closes (0 for the first)."""
        if self.last is None:
            self.first = self.last = t
            return 0.0
        d = t - self.last
        self.last = t
        self.intervals += 1
        self.max_gap_s = max(self.max_gap_s, d)
        if d > 1.5 * self.period_s:
            self.gaps += 1
            self.frames_missed += max(0, round(d / self.period_s) - 1)
            return d
        self.n += 1
        delta = d - self.mean
        self.mean += delta / self.n
        self.m2 += delta * (d - self.mean)
        return d

    @property
    def rate_hz(self) -> float:
        """Frames per second over the stamps, gaps included (what came, not what was due)."""
        return self.intervals / (self.last - self.first) if self.intervals and self.last > self.first else math.nan

    @property
    def jitter_s(self) -> float:
        """Standard deviation of the intervals that are not gaps (those are counted apart)."""
        return math.sqrt(self.m2 / (self.n - 1)) if self.n >= 2 else math.nan


class MocapDriver:
    """The capture side: connects (or loads the recording) and reads frames in a background thread.

    ``start()`` does the I/O (connect, wait for a frame with the body); construction only checks the config, so a
    dry build of the flight opens nothing.  Poses wait in ``queue`` (time order) for the node; ``latest`` is the
    newest.
    """

    def __init__(self, cfg: MocapConfig, *, clock=time.monotonic):
        for msg in cfg.check():  # as the validator does for hardware.mocap; here too for a driver built by hand
            raise ConfigError(f"hardware.mocap.{msg}")
        self.cfg = cfg
        self.clock = clock
        self.R_MO, self.p_MO = object_to_marker(cfg)
        self.queue: deque[MarkerPose] = deque()
        self.max_queue = int(2 * cfg.rate_hz) + 16
        self.latest: MarkerPose | None = None
        self.bodies: tuple[str, ...] = ()  # the names of every body the stream has carried, sorted
        self.error = ""  # why the reader stopped, if it did
        self.ended = False  # a recording played to its end
        self.frames = self.poses = self.body_missing = self.nonfinite = 0
        self.out_of_order = self.queue_drops = 0
        self.intervals = _Intervals(cfg.rate_hz)
        self._body_seen = False
        self._connected = False
        self._names: frozenset = frozenset()
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._started = False

    @property
    def started(self) -> bool:
        return self._started

    @property
    def source(self) -> str:
        """The stream in words, for messages: ``vicon at 192.168.1.10``, ``the recording x.mcap``."""
        c = self.cfg
        if c.type == "recorded":
            return f"the recording {c.recorded_path}"
        return f"{c.type} at {c.hostname}" if c.hostname else c.type

    # -- start and stop -------------------------------------------------------------------------------------

    def start(self) -> None:
        """Connect (in the reader thread) and wait for a frame holding ``rigid_body``; or load the recording."""
        if self._started:
            return
        cfg = self.cfg
        if cfg.type == "recorded":
            rows = self._load_recording()
            target, name = self._replay_loop, "mocap replay"
            args = (rows,)
        else:
            if cfg.type != "mock":
                why = probe_connect(cfg.type, cfg.hostname, cfg.timeout_s)
                if why:
                    self.error = why
                    raise MocapError(f"hardware.mocap.hostname: {why}")
            target, name, args = self._live_loop, f"mocap {self.source}", ()
        self._started = True
        self._thread = threading.Thread(target=target, args=args, name=name, daemon=True)
        self._thread.start()
        if cfg.type != "recorded":
            try:
                self._await_body()
            except BaseException as exc:
                self.error = self.error or str(exc) or type(exc).__name__
                self.close()
                raise

    def close(self) -> None:
        """Stop the reader (idempotent).  A reader blocked in a backend's ``connect`` cannot be stopped: it is
        left behind (a daemon thread), as is one whose ``waitForNextFrame`` does not return within 1 s."""
        self._stop.set()
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(timeout=1.0)

    def _await_body(self) -> None:
        cfg = self.cfg
        deadline = self.clock() + cfg.timeout_s
        while self.clock() < deadline and not self._body_seen and not self.error:
            time.sleep(0.002)
        if self.error:
            raise MocapError(f"hardware.mocap: {self.error}")
        if self._body_seen:
            return
        if not self._connected:
            raise MocapError(f"hardware.mocap.hostname: no connection to {self.source} within {cfg.timeout_s:g} s")
        if not self.frames:
            raise MocapError(f"hardware.mocap: connected to {self.source}, but no frame within {cfg.timeout_s:g} s")
        streamed = ", ".join(sorted(self._names)) if self._names else "none (is any object enabled for streaming?)"
        raise MocapError(f"hardware.mocap.rigid_body: no body {cfg.rigid_body!r} in the stream of {self.source} "
                         f"within {cfg.timeout_s:g} s ({self.frames} frames); the bodies streamed: {streamed}")

    # -- the readers ----------------------------------------------------------------------------------------

    def _live_loop(self) -> None:
        import motioncapture

        from vitlctl.core import so3

        cfg = self.cfg
        params = {"rigid_bodies": cfg.mock_bodies} if cfg.type == "mock" else {"hostname": cfg.hostname}
        try:
            mc = motioncapture.connect(cfg.type, params)
        except Exception as exc:  # noqa: BLE001 - the backend's RuntimeError, turned into one line
            self.error = f"cannot connect to {self.source}: {_reason(str(exc))}"
            return
        self._connected = True
        name = cfg.rigid_body
        try:
            while not self._stop.is_set():
                mc.waitForNextFrame()
                now = self.clock()
                bodies = mc.rigidBodies
                rb = bodies.get(name)
                if not self._names.issuperset(bodies):  # a body not seen before
                    self._names = self._names.union(bodies)
                    self.bodies = tuple(sorted(self._names))
                if rb is None:
                    self._frame(now - cfg.latency_s, None, None)
                    continue
                r = rb.rotation
                q = np.array([r.w, r.x, r.y, r.z], dtype=float)
                p_wo = np.asarray(rb.position, dtype=float)  # float32 from the library
                if np.all(np.isfinite(q)) and float(q @ q) > 1e-12 and np.all(np.isfinite(p_wo)):
                    p, R = marker_pose(p_wo, so3.from_quat(q), self.R_MO, self.p_MO)
                else:  # occluded (NaN) or a zero quaternion: no rotation to make
                    p, R = p_wo, np.full((3, 3), math.nan)
                self._frame(now - cfg.latency_s, p, R)
        except Exception as exc:  # noqa: BLE001 - a reader must say why it stopped, not die silently
            if not self._stop.is_set():
                self.error = f"reading {self.source} failed: {exc}"
                log.error("mocap: %s; no more poses", self.error)
        finally:
            del mc  # here, in the only thread that ever used it

    def _load_recording(self) -> list[tuple[float, float, np.ndarray, np.ndarray]]:
        """``(t_arrival, t, p, R)`` of every ``/mocap`` message of the log, in log order; one-line errors."""
        from vitlctl.records import LogReadError, read_log

        path = self.cfg.recorded_path
        try:
            contents = read_log(path, ["mocap"], recover=True)
        except (FileNotFoundError, LogReadError) as exc:
            raise MocapError(f"hardware.mocap.recorded_path: {exc}") from None
        rows = contents.rows.get("mocap", [])
        if not rows:
            raise MocapError(f"hardware.mocap.recorded_path: {path} has no /mocap messages")
        line = contents.health.line()
        if line:
            log.warning("mocap (recorded): %s", line)

        def arr(v, shape):
            a = np.asarray([math.nan if x is None else x for x in np.ravel(np.asarray(v, dtype=object))], float)
            return a.reshape(shape)

        return [(ns * 1e-9, float(r["t"]), arr(r["p"], 3), arr(r["R"], (3, 3)))
                for ns, r in zip(contents.log_ns["mocap"], rows)]

    def _replay_loop(self, rows) -> None:
        """Deliver each pose at its recorded arrival and stamp it with its recorded capture time, both relative
        to the first arrival and put on this host's clock at the start."""
        s0 = self.clock()
        a0 = rows[0][0]
        last_t = -math.inf
        for t_arrival, t, p, R in rows:
            due = s0 + (t_arrival - a0)
            while not self._stop.is_set():
                wait = due - self.clock()
                if wait <= 0:
                    break
                self._stop.wait(min(wait, 0.05))
            if self._stop.is_set():
                return
            if t <= last_t:
                self.out_of_order += 1
                continue
            last_t = t
            self._frame(s0 + (t - a0), p, R)  # T_WM as recorded: T_MO was applied when it was recorded
        self.ended = True
        log.info("mocap: %s played to its end (%d frames, %d frames missed in %d gaps)", self.source, self.frames,
                 self.intervals.frames_missed, self.intervals.gaps)

    def _frame(self, stamp: float, p: np.ndarray | None, R: np.ndarray | None) -> None:
        """One frame of the stream stamped ``stamp``, with the marker pose ``(p_WM, R_WM)``, non-finite where the
        body was not tracked, or ``None`` where the frame did not hold it."""
        self.frames += 1
        iv = self.intervals
        gaps = iv.gaps
        d = iv.add(stamp)
        if iv.gaps != gaps and _decade(iv.gaps):
            log.warning("mocap (%s): gaps in the frames so far: %d (the last %.1f ms)", self.source, iv.gaps, d * 1e3)
        if p is None:
            if self._body_seen:
                self.body_missing += 1
                if _decade(self.body_missing):
                    log.warning("mocap (%s): frames without body %r so far: %d", self.source, self.cfg.rigid_body,
                                self.body_missing)
            return
        self._body_seen = True
        if not (np.all(np.isfinite(p)) and np.all(np.isfinite(R))):
            self.nonfinite += 1
            if _decade(self.nonfinite):
                log.warning("mocap (%s): frames with body %r not tracked (NaN: occluded) so far: %d", self.source,
                            self.cfg.rigid_body, self.nonfinite)
            return
        pose = MarkerPose(stamp, p, R)
        if len(self.queue) >= self.max_queue:
            self.queue.popleft()
            self.queue_drops += 1
        self.queue.append(pose)
        self.latest = pose
        self.poses += 1

    def counts(self) -> dict:
        iv = self.intervals
        return {
            "frames": self.frames, "poses": self.poses, "body_missing": self.body_missing,
            "nonfinite": self.nonfinite, "gaps": iv.gaps, "frames_missed": iv.frames_missed,
            "dropouts": self.body_missing + self.nonfinite + iv.frames_missed, "max_gap_s": iv.max_gap_s,
            "out_of_order": self.out_of_order, "rate_hz": _num(iv.rate_hz), "jitter_s": _num(iv.jitter_s),
            "bodies": list(self.bodies), "queue_drops": self.queue_drops, "error": self.error, "ended": self.ended,
        }


class MocapNode(DriverNode):
    """The ``vicon`` node of ``hardware=lab`` (whichever system ``type`` names): ``T_WM`` of the tracked object
    on the run's clock (``/mocap``), from a ``MocapDriver`` (``vitlctl_lab.driver_node``)."""

    name = "vicon"
    topic = "mocap"
    what = "mocap"
    publishes = ("mocap",)

    def __init__(self, cfg: MocapConfig, dt_s: float, *, clock=time.monotonic):
        super().__init__(MocapDriver(cfg, clock=clock), dt_s, lambda s, t_run: MocapPose(t_run, s.p, s.R), clock=clock)
        self.cfg = cfg
