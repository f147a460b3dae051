"""Config schema of the lab's real camera source (light: no cv2, no numpy; ``vitlctl_lab.camera`` builds from it).

Not the ``camera`` group (``vitlctl.config.camera.CameraConfig``: intrinsics and T_BC, which a real camera's
calibration must fill in); this says where its frames come from.
"""

from __future__ import annotations

from dataclasses import dataclass

from vitlctl.config.fields import fld


def is_live(source: str) -> bool:
    """A device (an index such as ``0``, a ``/dev/`` node) or a stream URL (``rtsp://...``), not a video file:
    frames are stamped when they arrive and never paced."""
    s = source.strip()
    return s.isdigit() or s.startswith("/dev/") or "://" in s


@dataclass
class CameraSourceConfig:
    """Frames from a real camera or a video file through OpenCV's ``VideoCapture``, in place of rendered ones."""

    source: str = fld("0", "a device index (0: /dev/video0), a /dev/ node or stream URL, or a video file's path")
    rate_hz: float = fld(30.0, "expected frame rate: asked of a device; a file plays at its own (CAP_PROP_FPS), or "
                               "at this where it gives none; gaps over 1.5 periods are counted", unit="Hz", gt=0,
                         le=1000, why="no camera the estimator can use delivers more")
    width_px: int = fld(0, "frame width to ask a device for (0: as it gives); a file plays at its own size",
                        unit="px", ge=0, le=8192, why="8K")
    height_px: int = fld(0, "frame height to ask a device for (0: as it gives)", unit="px", ge=0, le=8192,
                         why="8K")
    latency_s: float = fld(0.0, "capture-to-delivery latency of a device: a frame is stamped at its arrival less "
                                "this (measure it: film a running clock on the screen); not applied to a file, "
                                "whose frames are stamped on their pacing grid", unit="s", ge=0, le=2.0,
                           why="a frame older than that is no live view")
    timeout_s: float = fld(2.0, "how long start waits for the first frame, and how long a device may give none "
                                "before the reader stops with an error", unit="s", gt=0, le=30,
                           why="a start that waits longer hangs the launch")
    loop: bool = fld(False, "a video file: play it again from its first frame at its end (false: the source ends)")

    def check(self):
        """The rules across fields, each a message naming its key (the validator prefixes the option's path)."""
        src = self.source.strip()
        if not src:
            yield "source: empty; a device index (0) or a video file's path"
            return
        if (self.width_px == 0) != (self.height_px == 0):
            yield (f"width_px, height_px: set both (the size to ask the device for) or neither (0: as it gives); "
                   f"got {self.width_px} x {self.height_px}")
        live = is_live(src)
        if not live and (self.width_px or self.height_px):
            yield (f"width_px: a video file plays at its own size ({src}); leave width_px and height_px 0 "
                   f"(to_rgb resizes for the estimator)")
        if live and self.loop:
            yield f"loop: only a video file can loop; source {src} is a live device or stream"
