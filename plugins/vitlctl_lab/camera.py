"""A real camera, or a video file, as the source of the estimator's frames (OpenCV ``VideoCapture``), in place of the
ground renderer.

Frames
------
A reader thread reads the source; :meth:`CameraSource.latest` is the newest frame, ``(stamp, bgr)``: OpenCV's
(H, W, 3) uint8 BGR, stamped on the host's monotonic clock at its capture.  A device or stream is read as fast as
it delivers and a frame is stamped ``clock() - latency_s`` on arrival.  A video file is paced: frame ``i`` of a pass
is read at ``s0 + i / fps``, the file's ``CAP_PROP_FPS`` (``rate_hz`` where it gives none), and stamped with that
time; a frame that does not decode takes its slot as it would on a camera.

The estimator's frames
----------------------
The ground renderer's frames travel as ``vitlctl.messages.Image(t, frame, instance, pixels, p_SC, R_SC)``:
``pixels`` (H, W, 3) uint8 RGB at the ``camera`` group's ``height_px`` x ``width_px`` (what ``TnnmoEstimator``
checks: another size is its ``wrong_size``), ``t`` the capture time on the run's clock, ``p_SC``/``R_SC`` the pose
it was rendered from (truth for evaluation and the oracle, never read by the filter or by TNN-MO).
:func:`to_rgb` and :func:`image_message` make that message from a :class:`CameraFrame`.  Where it plugs in
(``hardware.use_camera=true``: ``LabHardware.frame_source``): the ground role (``vitlctl.runtime.roles.run_ground``),
at each grid slot ``(j, k)``, takes ``f = source.latest_frame()`` instead of ``renderer.render(T_SC, rng)`` and
pushes ``source.image(f, f.t_host - t0, j, k, cam.width, cam.height, T_SC)`` on ``image.<k>``, ``t0`` being the
host time of the run's t = 0 and ``T_SC`` the camera pose from the latest motion-capture pose (none yet: NaN); a
slot with no frame newer than the last one sent sends nothing (``camera_stale`` in the ground's status).  The
frame's ``t`` is then the camera's capture time, not the mocap pose's; the ``camera`` group must hold the real
camera's calibration (intrinsics and T_BC) at the size the estimator sees: resizing scales fx, cx by the width's
ratio and fy, cy by the height's, and a change of aspect ratio distorts.

Counted, logged, in ``counts()``: ``frames`` (delivered); ``failed_reads`` (reads that gave no frame: on a file,
ones a later frame followed, i.e. corrupt frames; on a device, every one); ``frames_missing`` (a file that ends
before the frame count in its header: truncated); ``wrong_size`` (frames of another size than the first, dropped);
``loops`` (``loop``: passes restarted); ``ended`` (a file played to its end); ``rate_hz`` (measured on the
deliveries), ``jitter_s``, ``gaps`` (intervals over 1.5 periods) and ``max_gap_s``; ``file_fps``; the frames'
``width_px`` and ``height_px``; ``error`` (why the reader stopped).  A source that cannot be opened, or gives no
frame within ``timeout_s``, is one line (:class:`CameraError`).
"""

from __future__ import annotations

import logging
import math
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from vitlctl.config import ConfigError
from vitlctl.messages import Image
from vitlctl_lab.config_camera import CameraSourceConfig, is_live
from vitlctl_lab.imu_vn100 import _decade, _num
from vitlctl_lab.mocap import _Intervals

log = logging.getLogger(__name__)

END_AFTER = 3
"""Failed reads in a row, short of a file's frame count, taken as its end (a truncated file); fewer, followed by a
frame, are corrupt frames."""


class CameraError(ConfigError):
    """The camera source could not be started (no such file or device, nothing decodable): one line naming it."""


@dataclass(frozen=True, slots=True)
class CameraFrame:
    """One frame as OpenCV gives it, stamped on the host's monotonic clock (capture time)."""

    t_host: float
    index: int  # frames delivered before it
    bgr: np.ndarray  # (H, W, 3) uint8 BGR


def to_rgb(bgr: np.ndarray, width_px: int = 0, height_px: int = 0) -> np.ndarray:
    """The estimator's form of a frame: (H, W, 3) uint8 RGB, contiguous, resized to ``width_px`` x ``height_px``
    where given and different (area-averaged when shrinking).  Pure."""
    import cv2

    rgb = cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
    h, w = rgb.shape[:2]
    if width_px and height_px and (w, h) != (width_px, height_px):
        shrink = width_px * height_px < w * h
        rgb = cv2.resize(rgb, (width_px, height_px), interpolation=cv2.INTER_AREA if shrink else cv2.INTER_LINEAR)
    return np.ascontiguousarray(rgb)


def image_message(frame: CameraFrame, t_run: float, grid_frame: int, instance: int, width_px: int, height_px: int,
                  T_SC=None) -> Image:
    """The ``Image`` a rendered frame would be: ``t_run`` its capture time on the run's clock, the pixels by
    :func:`to_rgb`, ``T_SC`` (a ``vitlctl.frames.Pose``) the camera pose from motion capture, or NaN where none."""
    if T_SC is None:
        p, R = np.full(3, math.nan), np.full((3, 3), math.nan)
    else:
        p, R = np.asarray(T_SC.p, float), np.asarray(T_SC.R, float)
    return Image(float(t_run), int(grid_frame), int(instance), to_rgb(frame.bgr, width_px, height_px), p, R)


class CameraSource:
    """A device, stream or video file read in a background thread; ``latest()`` is its newest frame.

    ``start()`` opens it and waits for the first frame; construction only checks the config.
    """

    def __init__(self, cfg: CameraSourceConfig, *, clock=time.monotonic):
        for msg in cfg.check():
            raise ConfigError(f"hardware.camera.{msg}")
        self.cfg = cfg
        self.clock = clock
        self.source = cfg.source.strip()
        self.live = is_live(self.source)
        self.error = ""  # why the reader stopped, if it did
        self.ended = False
        self.frames = self.failed_reads = self.frames_missing = self.wrong_size = self.loops = 0
        self.file_fps = math.nan
        self.frame_count = 0  # a file's, from its header (0: it gives none)
        self.size: tuple[int, int] | None = None  # (width, height) of the frames
        self.intervals = _Intervals(cfg.rate_hz)
        self._latest: CameraFrame | None = None
        self._cap = None
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()

    @property
    def started(self) -> bool:
        return self._thread is not None

    @property
    def what(self) -> str:
        """The source in words, for messages."""
        if self.source.isdigit():
            return f"video device {self.source}"
        return self.source if self.live else f"video file {self.source}"

    # -- start and stop -------------------------------------------------------------------------------------

    def start(self) -> None:
        """Open the source and wait for its first frame (``timeout_s``)."""
        if self._thread is not None:
            return
        import cv2

        cfg = self.cfg
        if not self.live and not Path(self.source).is_file():
            raise CameraError(f"hardware.camera.source: no such video file: {self.source}")
        cap = cv2.VideoCapture(int(self.source) if self.source.isdigit() else self.source)
        if not cap.isOpened():
            cap.release()
            why = ("no such device, or it is in use" if self.live else "not a video OpenCV can read")
            raise CameraError(f"hardware.camera.source: cannot open {self.what} ({why})")
        if self.live:
            if cfg.width_px:
                cap.set(cv2.CAP_PROP_FRAME_WIDTH, cfg.width_px)
                cap.set(cv2.CAP_PROP_FRAME_HEIGHT, cfg.height_px)
            cap.set(cv2.CAP_PROP_FPS, cfg.rate_hz)
        else:
            fps = cap.get(cv2.CAP_PROP_FPS)
            self.file_fps = fps if math.isfinite(fps) and 0 < fps <= 1000 else math.nan
            self.frame_count = max(0, int(cap.get(cv2.CAP_PROP_FRAME_COUNT)))
            if not math.isnan(self.file_fps):
                self.intervals = _Intervals(self.file_fps)
        self._cap = cap
        self._thread = threading.Thread(target=self._live_loop if self.live else self._file_loop,
                                        name=f"camera {self.source}", daemon=True)
        self._thread.start()
        deadline = self.clock() + cfg.timeout_s
        while self.clock() < deadline and self._latest is None and not self.error and not self.ended:
            time.sleep(0.002)
        if self._latest is None:
            why = self.error or ("it has no frame OpenCV can decode" if self.ended else
                                 f"no frame within {cfg.timeout_s:g} s")
            self.error = self.error or why
            self.close()
            raise CameraError(f"hardware.camera.source: {self.what}: {why}")

    def close(self) -> None:
        """Stop the reader and release the source (idempotent)."""
        self._stop.set()
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(timeout=2.0)

    def latest(self) -> tuple[float, np.ndarray] | None:
        """``(stamp, bgr)`` of the newest frame (host monotonic capture time; OpenCV's BGR), or ``None`` before
        the first."""
        f = self._latest
        return None if f is None else (f.t_host, f.bgr)

    @staticmethod
    def image(frame: CameraFrame, t_run: float, grid_frame: int, instance: int, width_px: int, height_px: int,
              T_SC=None) -> Image:
        """The estimator's ``Image`` of ``frame`` (:func:`image_message`): what the ground role sends."""
        return image_message(frame, t_run, grid_frame, instance, width_px, height_px, T_SC)

    def latest_frame(self) -> CameraFrame | None:
        """The newest frame with its index (a consumer tells a new frame from one it had by it)."""
        return self._latest

    # -- the readers ----------------------------------------------------------------------------------------

    def _deliver(self, stamp: float, img) -> bool:
        if img is None or img.ndim != 3 or img.shape[2] != 3 or img.dtype != np.uint8:
            return False
        size = (img.shape[1], img.shape[0])
        if self.size is None:
            self.size = size
        elif size != self.size:
            self.wrong_size += 1
            if _decade(self.wrong_size):
                log.warning("camera (%s): frames of %d x %d, not %d x %d, dropped so far: %d", self.what, *size,
                            *self.size, self.wrong_size)
            return True
        iv = self.intervals
        gaps = iv.gaps
        d = iv.add(self.clock())
        if iv.gaps != gaps and _decade(iv.gaps):
            log.warning("camera (%s): gaps in the frames so far: %d (the last %.1f ms)", self.what, iv.gaps, d * 1e3)
        self._latest = CameraFrame(stamp, self.frames, img)
        self.frames += 1
        return True

    def _failed(self) -> None:
        self.failed_reads += 1
        if _decade(self.failed_reads):
            log.warning("camera (%s): reads that gave no frame so far: %d", self.what, self.failed_reads)

    def _live_loop(self) -> None:
        cfg, cap = self.cfg, self._cap
        last_ok = self.clock()
        try:
            while not self._stop.is_set():
                ok, img = cap.read()
                now = self.clock()
                if ok and self._deliver(now - cfg.latency_s, img):
                    last_ok = now
                    continue
                self._failed()
                if now - last_ok > cfg.timeout_s:
                    self.error = f"no frame from {self.what} for {cfg.timeout_s:g} s (unplugged?)"
                    log.error("camera: %s; no more frames", self.error)
                    return
                self._stop.wait(0.005)
        finally:
            cap.release()

    def _file_loop(self) -> None:
        import cv2

        cap = self._cap
        period = 1.0 / (self.cfg.rate_hz if math.isnan(self.file_fps) else self.file_fps)
        s0 = self.clock()
        slot = 0  # on the pacing grid, over every pass
        read = pending = 0  # this pass: frames read (delivered or corrupt); failed reads since the last frame
        try:
            while not self._stop.is_set():
                due = s0 + slot * period
                while not self._stop.is_set() and (wait := due - self.clock()) > 0:
                    self._stop.wait(wait)
                if self._stop.is_set():
                    return
                ok, img = cap.read()
                if ok and self._deliver(due, img):
                    for _ in range(pending):  # a frame came after them: they were frames that did not decode
                        self._failed()
                    read += pending + 1
                    pending = 0
                    slot += 1
                    continue
                pending += 1
                past_count = self.frame_count and read + pending > self.frame_count
                if not past_count and pending < END_AFTER:
                    slot += 1  # a frame that does not decode takes its slot, as on a camera
                    continue
                # the end of this pass: a read past the header's count, or END_AFTER failures in a row short of it
                if self.frame_count and read < self.frame_count:
                    self.frames_missing += self.frame_count - read
                    log.warning("camera (%s): ends after %d of the %d frames its header counts (truncated?)",
                                self.what, read, self.frame_count)
                slot -= pending - 1  # the failures at the end were no frames: the next pass follows the last one
                read = pending = 0
                if not self.cfg.loop:
                    self.ended = True
                    return
                cap.release()
                cap = self._cap = cv2.VideoCapture(self.source)
                self.loops += 1
                if not cap.isOpened():
                    self.error = f"cannot open {self.what} again to loop"
                    log.error("camera: %s; no more frames", self.error)
                    return
        finally:
            cap.release()

    def counts(self) -> dict:
        iv = self.intervals
        w, h = self.size or (0, 0)
        return {
            "frames": self.frames, "failed_reads": self.failed_reads, "frames_missing": self.frames_missing,
            "wrong_size": self.wrong_size, "loops": self.loops, "ended": self.ended, "rate_hz": _num(iv.rate_hz),
            "jitter_s": _num(iv.jitter_s), "gaps": iv.gaps, "max_gap_s": iv.max_gap_s,
            "file_fps": _num(self.file_fps), "width_px": w, "height_px": h, "error": self.error,
        }
