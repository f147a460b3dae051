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
