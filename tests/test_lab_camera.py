"""The lab's camera source on video files written here (MJPG .avi, each frame showing its number): pacing at the
file's rate, frame order and stamps, a truncated and a corrupt file counted, loops, one-line open errors, and the
conversion to the estimator's ``Image``."""

from __future__ import annotations

import math
import sys
import time
from pathlib import Path

import numpy as np
import pytest

_PLUGINS = str(Path(__file__).resolve().parents[1] / "plugins")
if _PLUGINS not in sys.path:  # vitlctl_lab is not in pyproject's package list yet
    sys.path.append(_PLUGINS)

cv2 = pytest.importorskip("cv2")

from vitlctl.config import ConfigError  # noqa: E402
from vitlctl.frames import Pose  # noqa: E402
from vitlctl_lab.camera import CameraError, CameraFrame, CameraSource, image_message, to_rgb  # noqa: E402
from vitlctl_lab.config_camera import CameraSourceConfig, is_live  # noqa: E402

W, H, BLOCK = 160, 120, 8  # 20 blocks of 8 px across: frame i shows blocks 0..i white


def write_video(path: Path, n: int = 20, fps: float = 50.0) -> Path:
    out = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), fps, (W, H))
    assert out.isOpened()
    for i in range(n):
        img = np.zeros((H, W, 3), np.uint8)
        img[:, : (i + 1) * BLOCK] = 255
        img[:, :, 0] = 40  # blue in BGR: a channel to tell BGR from RGB by
        out.write(img)
    out.release()
    return path


def number(bgr: np.ndarray) -> int:
    """The frame number a frame shows (its white blocks less one)."""
    return int(np.count_nonzero(bgr[:, :, 2].reshape(H, W // BLOCK, BLOCK).mean(axis=(0, 2)) > 128)) - 1


def play(src: CameraSource, max_s: float = 3.0) -> tuple[list[CameraFrame], float]:
    """Start ``src``, poll its newest frame until it ends; the frames seen (each once) and the time it took."""
    t0 = time.monotonic()
    src.start()
    seen: list[CameraFrame] = []
    try:
        while time.monotonic() - t0 < max_s:
            f = src.latest_frame()
            if f is not None and (not seen or f.index != seen[-1].index):
                seen.append(f)
            if src.ended:
                break
            time.sleep(0.001)
        took = time.monotonic() - t0
    finally:
        src.close()
    f = src.latest_frame()
    if f.index != seen[-1].index:
        seen.append(f)
    return seen, took


def test_a_video_file_plays_paced_at_its_own_rate(tmp_path):
    path = write_video(tmp_path / "v.avi", n=20, fps=50.0)
    src = CameraSource(CameraSourceConfig(source=str(path), rate_hz=30.0))
    seen, took = play(src)
    s = src.counts()
    assert (s["frames"], s["failed_reads"], s["frames_missing"], s["wrong_size"]) == (20, 0, 0, 0)
    assert s["ended"] and s["error"] == "" and s["file_fps"] == 50.0  # the file's rate, not rate_hz
    assert (s["width_px"], s["height_px"]) == (W, H)
    assert s["rate_hz"] == pytest.approx(50.0, rel=0.05), s  # measured on the deliveries
    assert s["gaps"] == 0 and s["jitter_s"] < 3e-3
    assert 19 * 0.02 - 0.005 <= took <= 19 * 0.02 + 0.3
    assert all(f.bgr.shape == (H, W, 3) and f.bgr.dtype == np.uint8 for f in seen)
    assert len(seen) >= 18  # polled every ms: each 20 ms frame is seen, bar a stall of the test process
    for f in seen:
        assert number(f.bgr) == f.index  # in order, none skipped
        assert f.t_host - seen[0].t_host == pytest.approx((f.index - seen[0].index) * 0.02, abs=1e-9)  # its grid
    ts, bgr = src.latest()
    assert ts == seen[-1].t_host and number(bgr) == 19


def test_a_truncated_file_ends_early_with_its_missing_frames_counted(tmp_path):
    path = write_video(tmp_path / "v.avi", n=20, fps=100.0)
    data = path.read_bytes()
    cut = tmp_path / "cut.avi"
    cut.write_bytes(data[: len(data) // 2])  # its header still counts 20
    src = CameraSource(CameraSourceConfig(source=str(cut)))
    seen, _took = play(src)
    s = src.counts()
    assert s["ended"] and s["error"] == ""
    assert 0 < s["frames"] < 20 and s["frames_missing"] == 20 - s["frames"] and s["failed_reads"] == 0
    assert all(number(f.bgr) == f.index for f in seen)  # what is there is read in order


def test_a_corrupt_frame_is_counted_and_keeps_its_slot(tmp_path):
    path = write_video(tmp_path / "v.avi", n=20, fps=100.0)
    data = bytearray(path.read_bytes())
    soi = [i for i in range(len(data) - 1) if data[i] == 0xFF and data[i + 1] == 0xD8]  # each frame's JPEG start
    assert len(soi) == 20
    data[soi[5]:soi[6] - 8] = bytes(soi[6] - 8 - soi[5])  # frame 5's JPEG zeroed: it does not decode
    bad = tmp_path / "bad.avi"
    bad.write_bytes(bytes(data))
    src = CameraSource(CameraSourceConfig(source=str(bad)))
    seen, _took = play(src)
    s = src.counts()
    assert (s["frames"], s["failed_reads"], s["frames_missing"]) == (19, 1, 0) and s["ended"]
    numbers = [number(f.bgr) for f in seen]
    assert 5 not in numbers and numbers == sorted(numbers)
    for f, k in zip(seen, numbers):  # frame k stamped at slot k: 10 ms a frame, the corrupt one's slot kept
        assert f.t_host - seen[0].t_host == pytest.approx((k - numbers[0]) * 0.01, abs=1e-9)
    assert s["gaps"] == 1 and s["max_gap_s"] == pytest.approx(0.02, abs=0.008)


def test_a_looped_file_plays_again(tmp_path):
    path = write_video(tmp_path / "v.avi", n=5, fps=100.0)
    src = CameraSource(CameraSourceConfig(source=str(path), loop=True))
    src.start()
    try:
        time.sleep(0.2)
    finally:
        src.close()
    s = src.counts()
    assert not s["ended"] and s["loops"] >= 2 and 10 <= s["frames"] <= 21, s
    assert s["frames_missing"] == s["failed_reads"] == 0
    assert number(src.latest()[1]) == (s["frames"] - 1) % 5  # each pass from frame 0


def test_sources_that_cannot_be_opened_are_one_line_errors(tmp_path):
    with pytest.raises(CameraError, match=r"^hardware\.camera\.source: no such video file: .*nope\.avi$"):
        CameraSource(CameraSourceConfig(source=str(tmp_path / "nope.avi"))).start()
    junk = tmp_path / "junk.avi"
    junk.write_bytes(b"not a video" * 100)
    with pytest.raises(CameraError, match=r"^hardware\.camera\.source: cannot open video file .*junk\.avi \(not a "
                                          r"video OpenCV can read\)$"):
        CameraSource(CameraSourceConfig(source=str(junk))).start()
    with pytest.raises(CameraError, match=r"^hardware\.camera\.source: cannot open video device 57 \(no such device, "
                                          r"or it is in use\)$"):
        CameraSource(CameraSourceConfig(source="57")).start()


def test_config_checks():
    assert list(CameraSourceConfig().check()) == []
    assert list(CameraSourceConfig(source="0", width_px=640, height_px=480).check()) == []
    assert list(CameraSourceConfig(source="flight.avi", loop=True).check()) == []
    assert list(CameraSourceConfig(source=" ").check()) == ["source: empty; a device index (0) or a video file's path"]
    assert list(CameraSourceConfig(width_px=640).check()) == [
        "width_px, height_px: set both (the size to ask the device for) or neither (0: as it gives); got 640 x 0"]
    assert list(CameraSourceConfig(source="f.avi", width_px=640, height_px=480).check()) == [
        "width_px: a video file plays at its own size (f.avi); leave width_px and height_px 0 (to_rgb resizes for "
        "the estimator)"]
    assert list(CameraSourceConfig(source="/dev/video2", loop=True).check()) == [
        "loop: only a video file can loop; source /dev/video2 is a live device or stream"]
    assert [is_live(s) for s in ("0", "12", "/dev/video0", "rtsp://cam/1", "f.avi", "runs/a/0.mp4")] == [
        True, True, True, True, False, False]
    with pytest.raises(ConfigError, match=r"^hardware\.camera\.source: empty"):
        CameraSource(CameraSourceConfig(source=""))


def test_conversion_to_the_estimators_image():
    bgr = np.zeros((H, W, 3), np.uint8)
    bgr[..., 0], bgr[..., 1], bgr[..., 2] = 10, 20, 30
    rgb = to_rgb(bgr)
    assert rgb.shape == (H, W, 3) and rgb.dtype == np.uint8 and rgb.flags.c_contiguous
    assert rgb[0, 0].tolist() == [30, 20, 10]
    big = to_rgb(bgr, 640, 480)
    assert big.shape == (480, 640, 3) and big[240, 320].tolist() == [30, 20, 10]
    msg = image_message(CameraFrame(100.0, 3, bgr), 1.25, 7, 1, 640, 480)
    assert (msg.t, msg.frame, msg.instance, msg.pixels.shape) == (1.25, 7, 1, (480, 640, 3))
    assert np.isnan(msg.p_SC).all() and np.isnan(msg.R_SC).all() and msg.R_SC.shape == (3, 3)  # no truth
    T = Pose(np.eye(3), np.array([1.0, 2.0, 3.0]))
    msg = image_message(CameraFrame(100.0, 3, bgr), 1.25, 7, 1, 0, 0, T)
    assert msg.pixels.shape == (H, W, 3) and msg.p_SC.tolist() == [1.0, 2.0, 3.0]
    assert math.isclose(float(msg.R_SC.trace()), 3.0)
