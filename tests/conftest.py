import os
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]


def run_cli(*args, cwd=None, timeout=600):
    """Run ``vitlctl`` as a user would; returns the CompletedProcess."""
    env = dict(os.environ)
    env.setdefault("PYTHONWARNINGS", "ignore")
    return subprocess.run(
        [sys.executable, "-m", "vitlctl.cli", *args], cwd=cwd or REPO, env=env, capture_output=True, text=True,
        timeout=timeout,
    )


def free_base_port():
    """A base port whose slots (base .. base + 20) are all free on 127.0.0.1."""
    from vitlctl.runtime.wall import free_base_port as free

    return free(21)


@pytest.fixture
def cli():
    return run_cli


class RecordingBus:
    """A node's bus that keeps what it is given: ``sent`` is ``[(topic, msg), ...]``."""

    def __init__(self):
        self.sent = []

    def publish(self, topic, msg, delay_s=0.0):
        self.sent.append((topic, msg))


def write_video(path, frame, n=50, fps=25.0, w=160, h=120):
    """An MJPG file of ``n`` frames, frame ``i`` being ``frame(i, h, w)`` (BGR uint8)."""
    import cv2

    out = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), fps, (w, h))
    for i in range(n):
        out.write(frame(i, h, w))
    out.release()
    return path
