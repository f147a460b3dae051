"""Config schema of the lab's motion capture through libmotioncapture (light: no ``motioncapture``, no numpy;
``vitlctl_lab.mocap`` builds from it).

The one transform to configure, and why it is this one
------------------------------------------------------
``/mocap`` holds ``T_WM``, the project's marker frame M in the world W (``vitlctl.frames``), and every consumer
(``marker_to_body_in_ship``: the estimators, the DKF, the failsafe) reads it as *M's axes are the body's* (``R_WB =
R_WM``) and *M's origin is ``vehicle.marker_offset_m`` in B* (``p_WB = p_WM - R_WM marker_offset_m``).  The capture
software reports ``T_WO`` instead: the tracked object O as it was defined there (its origin and axes set when the
object was created: the markers' centroid, the object's pose at creation), not necessarily M.  So the config says
where O sits in M, ``T_MO``, and the driver publishes ``T_WM = T_WO T_MO^-1``:

    R_WM = R_WO R_MO^T,   p_WM = p_WO - R_WM p_MO

with ``R_MO`` from ``object_to_marker_rpy_deg`` (O's axes in M, that is in the body, as the IMU's
``sensor_to_body_rpy_deg`` gives the sensor's) and ``p_MO`` = ``object_to_marker_position_m`` (O's origin in M,
metres along the body's axes).  The defaults (zero) say "M is the tracked object": set
``vehicle.marker_offset_m`` to where the object's origin is in the body, and the rotation only if the object was
created with axes that are not the body's (FLU) -- e.g. ``[0, 0, 90]`` when its x points to the body's left.  Where
``marker_offset_m`` is kept at another point, ``position`` is ``p_BO - marker_offset_m`` (the object's origin in B,
less M's).  It is this form, not the object's pose in the body, because it needs nothing of the vehicle's config:
the driver stands on its own, and the vehicle's ``marker_offset_m`` stays the one place that puts M in the body.

W is the capture system's own world frame and must be z up (Vicon and Qualisys are; OptiTrack's Motive streams y
up unless its streaming "Up Axis" is set to Z).  libmotioncapture gives metres and scalar-first quaternions.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass

from vitlctl.config.fields import fld

NETWORK_TYPES = ("vicon", "optitrack", "optitrack_closed_source", "qualisys", "vrpn", "nokov")
"""The libmotioncapture backends that talk to a capture server (they need its ``hostname``)."""
MOCAP_TYPES = (*NETWORK_TYPES, "mock", "recorded")

_NUM = r"\s*[-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?\s*"
_MOCK_BODY = re.compile(rf"\s*([^(),;\s]+)\s*\(({_NUM}(?:,{_NUM}){{6}})\)\s*")


def parse_mock_bodies(text: str) -> dict[str, tuple[tuple[float, float, float], tuple[float, float, float, float]]]:
    """``name(x,y,z,qw,qx,qy,qz);name2(...)`` -> ``{name: ((x, y, z), (qw, qx, qy, qz))}``; a ``ValueError``
    naming the part that does not parse, or a repeated name.  Pure."""
    out: dict = {}
    for part in text.strip().rstrip(";").split(";"):
        m = _MOCK_BODY.fullmatch(part)
        if m is None:
            raise ValueError(f"{part.strip()!r} is not name(x,y,z,qw,qx,qy,qz)")
        name, v = m.group(1), [float(s) for s in m.group(2).split(",")]
        if name in out:
            raise ValueError(f"body {name!r} is given twice")
        out[name] = (tuple(v[:3]), tuple(v[3:]))
    return out


@dataclass
class MocapConfig:
    """Motion capture through libmotioncapture (``motioncapture``): one tracked object, published as ``/mocap``."""

    type: str = fld("vicon", "libmotioncapture backend; mock: its simulated bodies (mock_bodies); recorded: the "
                             "/mocap topic of a flight log replayed at its recorded times (recorded_path)",
                    choices=MOCAP_TYPES)
    hostname: str = fld("", "address of the capture server (vicon: the DataStream host; qualisys: QTM; vrpn: "
                            "host[:port]; optitrack, nokov: the streaming PC); every type but mock and recorded "
                            "needs it")
    rigid_body: str = fld("vitl", "name of the tracked object, as the capture software names it (Vicon: the "
                                  "subject); its pose is the one published")
    object_to_marker_position_m: list[float] = fld(
        [0.0, 0.0, 0.0], "p_MO: the tracked object's origin in the marker frame M (M's axes are the body's; "
        "vehicle.marker_offset_m puts M's origin in the body): p_WM = p_WO - R_WM p_MO.  Zero: M's origin is the "
        "object's", unit="m", length=3)
    object_to_marker_rpy_deg: list[float] = fld(
        [0.0, 0.0, 0.0], "roll, pitch, yaw (Z-Y-X, vitlctl.core.so3.from_rpy) of R_MO, the tracked object's axes in "
        "M, that is in the body (FLU): R_WM = R_WO R_MO^T.  Zero: the object was created with the body's axes",
        unit="deg", length=3)
    latency_s: float = fld(0.005, "capture-to-delivery latency: a frame is stamped at its arrival less this "
                                  "(libmotioncapture 1.1 gives no capture time); ignored by recorded, whose stamps "
                                  "are capture times already", unit="s", ge=0, le=1.0,
                           why="a pose older than that is no motion capture")
    rate_hz: float = fld(200.0, "expected frame rate (the capture system's; mock: 100): gaps between frames over "
                                "1.5 periods are counted as frames missed", unit="Hz", gt=0, le=2000,
                         why="no capture system streams faster")
    rate_tol: float = fld(0.05, "hw check and the preflight: the measured frame rate may differ from rate_hz by "
                                "this share (libmotioncapture's mock sleeps 10 ms a frame in its own loop: 99 Hz "
                                "idle, 94 Hz on two busy cores)", gt=0, lt=1)
    mock_bodies: str = fld("", "type mock: the bodies it simulates, name(x,y,z,qw,qx,qy,qz);name2(...) with the "
                               "position in m and a scalar-first quaternion (libmotioncapture's rigid_bodies)")
    recorded_path: str = fld("", "type recorded: an MCAP flight log of this project whose /mocap topic is replayed")
    timeout_s: float = fld(2.0, "how long start waits for the connection and for a frame holding rigid_body",
                           unit="s", gt=0, le=30, why="a start that waits longer hangs the launch")

    def check(self):
        """The rules across fields, each a message naming its key (the validator prefixes the option's path)."""
        if self.type not in MOCAP_TYPES:
            yield f"type: must be one of {', '.join(MOCAP_TYPES)}; got {self.type!r}"
            return
        if self.type in NETWORK_TYPES and not self.hostname.strip():
            yield f"hostname: type {self.type} needs the address of its capture server"
        if self.type != "recorded" and not self.rigid_body.strip():
            yield "rigid_body: empty; the name of the tracked object is needed"
        if self.type == "recorded" and not self.recorded_path.strip():
            yield "recorded_path: type recorded needs the MCAP flight log to replay"
        if self.type != "recorded" and self.recorded_path.strip():
            yield f"recorded_path: only type recorded reads it (type is {self.type}); leave it empty"
        if self.type == "mock":
            if not self.mock_bodies.strip():
                yield "mock_bodies: type mock needs at least one body, name(x,y,z,qw,qx,qy,qz)"
            else:
                try:
                    bodies = parse_mock_bodies(self.mock_bodies)
                except ValueError as exc:
                    yield f"mock_bodies: {exc}"
                else:
                    for name, (_p, q) in bodies.items():
                        if math.hypot(*q) < 1e-6:
                            yield f"mock_bodies: body {name!r} has a zero quaternion"
        elif self.mock_bodies.strip():
            yield f"mock_bodies: only type mock reads it (type is {self.type}); leave it empty"
