"""The web GUI's settings (the root's ``viewer``; ``gui=true`` on ``vitlctl fly`` opens it)."""

from __future__ import annotations

import ipaddress
import os
import re
from dataclasses import dataclass

from vitlctl.config.fields import fld

LOOPBACK_HOSTS = ("127.0.0.1", "localhost", "::1")
MIN_TOKEN_CHARS = 16
_URL_SAFE = re.compile(r"[A-Za-z0-9._~-]+")
MISSIONS_DIR_ENV = "VITLCTL_MISSIONS_DIR"
# The same folder as conf/config.yaml's hydra.searchpath entry (one formula, as OmegaConf writes it and as Python does).
MISSIONS_DIR_DEFAULT = "${oc.env:" + MISSIONS_DIR_ENV + ",${oc.env:HOME,''}/.config/vitlctl/missions}"


def searched_missions_dir() -> str:
    """The user's missions folder Hydra searches: ``$VITLCTL_MISSIONS_DIR``, else ``$HOME/.config/vitlctl/missions``."""
    return os.environ.get(MISSIONS_DIR_ENV, os.environ.get("HOME", "") + "/.config/vitlctl/missions")


def is_loopback(host: str) -> bool:
    """Whether ``host`` (a name or an address) is this machine's loopback: 127.0.0.0/8, ::1 or localhost."""
    h = host.strip().strip("[]").lower()
    try:
        return ipaddress.ip_address(h).is_loopback
    except ValueError:
        return h == "localhost"


@dataclass
class ViewerConfig:
    """The operator's GUI (viser): where it listens, how often it draws, and what a plan may do."""

    host: str = fld(
        "127.0.0.1", "address the GUI binds; 127.0.0.1 keeps it on this machine (0.0.0.0 opens it to the network)"
    )
    port: int = fld(
        8080, "TCP port of the GUI (0: any free port; a busy port moves to the next free one)", ge=0, le=65535
    )
    update_rate_hz: float = fld(10.0, "rate of the 3D poses and the live panel", unit="Hz", gt=0, le=60)
    plot_rate_hz: float = fld(
        2.0, "rate of the time-series plots and the trails (each redraw resends them)", unit="Hz", gt=0, le=20
    )
    plot_window_s: float = fld(20.0, "sliding window of the time-series plots", unit="s", gt=0)
    trail_s: float = fld(120.0, "length of the desired / estimated / true trails (0: the whole flight)", unit="s", ge=0)
    history_rate_hz: float = fld(
        50.0, "rate at which the GUI keeps poses for trails and plots (decimated from 200 Hz)", unit="Hz", gt=0
    )
    buffer_messages: int = fld(
        20000, "bound of the flight-to-GUI message buffer (drop-oldest, drops are counted)", gt=0
    )
    camera_rate_hz: float = fld(
        2.0,
        "rate of the camera frame the GUI renders from the true pose when the stream has none (0: off)",
        unit="Hz",
        ge=0,
    )
    camera_width_px: int = fld(
        640, "width of the camera frame sent to the browser's camera window (downscaled; never enlarged)", unit="px",
        gt=0,
    )
    follow_vehicle: bool = fld(
        True, "the 3D view starts framing the vehicle and moves with it (the View tab's 'follow vehicle' toggle)"
    )
    max_splats: int = fld(200000, "most 3DGS Gaussians sent to the browser (a larger .ply is subsampled)", gt=0)
    max_speed_mps: float = fld(1.5, "highest horizontal speed a plan may ask of the vehicle", unit="m/s", gt=0)
    max_climb_speed_mps: float = fld(0.8, "highest vertical speed a plan may ask", unit="m/s", gt=0)
    max_accel_mps2: float = fld(2.0, "highest acceleration a plan may ask", unit="m/s^2", gt=0)
    max_thrust_fraction: float = fld(0.8, "share of the rotors' full thrust a plan may need at its peak", gt=0, le=1)
    runs_dir: str = fld("runs", "folder under which flights started from the GUI write runs/<date>/<time>-<mission>")
    missions_dir: str = fld(
        MISSIONS_DIR_DEFAULT,
        "config folder of the user's own missions: the GUI's 'Save as mission config' writes <dir>/mission/<name>.yaml "
        "(never into the source tree), and Hydra searches it after conf/, so `vitlctl fly +mission=<name>` flies it; "
        f"it is ${MISSIONS_DIR_ENV} when set, else ~/.config/vitlctl/missions: move it with that variable (Hydra's "
        "search path follows it; a value set here alone is refused)",
    )
    keep_open: bool = fld(True, "after a `vitlctl fly ... gui=true` flight, keep serving until Ctrl-C")
    token: str = fld(
        "",
        "operator token a browser or script must present (the ?token=... of the printed URL) to open the GUI "
        f"and so Start, Land, Abort or Save; empty: a new random one each run, printed only (one set here: at least "
        f"{MIN_TOKEN_CHARS} URL-safe characters, and written to each run's config.yaml)",
    )
    require_token: bool = fld(
        True,
        "ask for the token; false is allowed only with a loopback host, and then any local user can fly "
        "(pages of other origins are refused either way)",
    )

    def check(self) -> list[str]:
        problems = []
        searched = searched_missions_dir()
        if not self.missions_dir.strip():
            problems.append(f"missions_dir: empty (is {MISSIONS_DIR_ENV} set to an empty string?)")
        elif self.missions_dir != searched:
            problems.append(
                f"missions_dir: Hydra searches {searched} for saved missions, not {self.missions_dir}: move the folder "
                f"with the environment variable {MISSIONS_DIR_ENV}={self.missions_dir} instead"
            )
        if self.token and len(self.token) < MIN_TOKEN_CHARS:
            problems.append(f"token: needs at least {MIN_TOKEN_CHARS} characters, got {len(self.token)}")
        elif self.token and not _URL_SAFE.fullmatch(self.token):
            problems.append("token: only letters, digits and . _ ~ - (it is part of a URL)")
        if not self.require_token and not is_loopback(self.host):
            problems.append(
                f"require_token: cannot be false when the GUI binds {self.host}, beyond loopback "
                f"({', '.join(LOOPBACK_HOSTS)})"
            )
        return problems
