"""The one message vocabulary, shared by both runtimes and the log.

Every message carries ``t``: the time it describes (capture time for sensor
data, not arrival time), in seconds on the run's clock.  Frames follow
``vitlctl.frames``: poses in the ship frame S unless a field says otherwise,
rotations as 3x3 ``R_ab`` matrices, angular rates in the body frame.
"""

from __future__ import annotations

from dataclasses import dataclass, fields

import numpy as np


@dataclass(frozen=True, slots=True)
class State:
    """True vehicle state from the plant (``/truth``)."""

    t: float
    x: np.ndarray  # p_SB [m]
    v: np.ndarray  # [m/s] in S
    R: np.ndarray  # R_SB
    omega: np.ndarray  # body rate [rad/s]
    rotor_speed: np.ndarray  # 4 rotors [rad/s]
    specific_force: np.ndarray  # accelerometer truth in B [m/s^2]
    on_ground: bool


@dataclass(frozen=True, slots=True)
class ImuSample:
    """One IMU reading in the body frame (``/imu``)."""

    t: float
    gyro: np.ndarray  # [rad/s]
    accel: np.ndarray  # specific force [m/s^2]


@dataclass(frozen=True, slots=True)
class MocapPose:
    """Motion-capture pose of the marker frame in the world frame W (``/mocap``)."""

    t: float  # capture time
    p: np.ndarray  # p_WM [m]
    R: np.ndarray  # R_WM


@dataclass(frozen=True, slots=True)
class PoseMeasurement:
    """A (delayed) pose fix of the camera in the ship frame (``/fix``), from a pose estimator.

    ``cov`` is the 6x6 covariance of the error ``[dp (in S), dtheta (right
    perturbation, in C)]`` with ``R_SC_true = R @ exp(dtheta)``.  The filter
    maps it to the body with the body-from-camera extrinsic (one place: its
    measurement model).
    """

    t: float  # capture time of the image the fix came from
    p: np.ndarray  # p_SC [m]
    R: np.ndarray  # R_SC
    cov: np.ndarray  # 6x6
    source: str  # "oracle", "tnnmo", ...
    instance: int  # which estimator instance produced it


@dataclass(frozen=True, slots=True)
class Image:
    """A rendered camera frame for one estimator instance (``/image.<k>``).

    ``t`` is the capture time: the time of the motion-capture pose it was
    rendered from, which ``p_SC``/``R_SC`` hold (ground truth for evaluation
    and for the oracle, never for the filter).
    """

    t: float
    frame: int  # index on the scheduling grid
    instance: int  # the estimator instance it is scheduled for
    pixels: np.ndarray  # (H, W, 3) uint8 RGB
    p_SC: np.ndarray
    R_SC: np.ndarray


@dataclass(frozen=True, slots=True)
class Status:
    """A process's live counters (``/status.<role>``), for the supervisor's display and the log."""

    t: float
    role: str
    values: dict


@dataclass(frozen=True, slots=True)
class Desired:
    """The mission's desired flat outputs at ``t`` (``/desired``)."""

    t: float
    x: np.ndarray
    v: np.ndarray
    a: np.ndarray
    jerk: np.ndarray
    snap: np.ndarray
    b1: np.ndarray  # desired heading direction in S
    phase: str


@dataclass(frozen=True, slots=True)
class Estimate:
    """Current-time state estimate (``/estimate``)."""

    t: float
    x: np.ndarray
    v: np.ndarray
    R: np.ndarray
    omega: np.ndarray
    bias_accel: np.ndarray
    cov_diag: np.ndarray  # diagonal of the error covariance (empty when the estimator has none)


@dataclass(frozen=True, slots=True)
class Covariance:
    """Full error covariance of the estimate at ``t`` (``/estimate_cov``, decimated).

    Error order ``[dtheta (B), dx, dv, dba(, dbg)]`` as in ``vitlctl.core.dkf``.
    """

    t: float
    P: np.ndarray


@dataclass(frozen=True, slots=True)
class FixOutcome:
    """What the filter did with one pose fix (``/dkf``)."""

    t: float  # capture time of the fix
    t_handled: float  # filter time when it was handled
    status: str  # applied, rejected, deferred, init
    reason: str  # rejection class, or ""
    nis: float  # normalised innovation squared (6 dof), nan if not computed
    instance: int


@dataclass(frozen=True, slots=True)
class Command:
    """Controller output (``/command``): wrench, rotor commands and the attitude it asked for."""

    t: float
    thrust: float  # [N]
    moment: np.ndarray  # [N m] in B
    rotor_speed_cmd: np.ndarray  # [rad/s]
    R_c: np.ndarray  # commanded attitude R_SBc
    armed: bool


@dataclass(frozen=True, slots=True)
class Event:
    """Something that happened (``/events``): phase changes, rejections, restarts."""

    t: float
    kind: str
    detail: str


@dataclass(frozen=True, slots=True)
class Failsafe:
    """The failsafe's decision (``/failsafe``): why, and where to land (``vitlctl.nodes.failsafe``)."""

    t: float
    reason: str  # vision_timeout, instances, position_sigma, geofence, imu, recording
    action: str  # land_here: stop and land where it is; land_at: stop, fly to target's x, y, land there
    target: np.ndarray  # (3,) in S: where land_at lands (x, y; the hold height is the vehicle's)
    backup: str  # the pose source the filter switches to ("none": dead reckoning)
    detail: str


@dataclass(frozen=True, slots=True)
class Recording:
    """The recorder's state (``/recording``): sent when writing the log fails (a full disk, a file-size limit)."""

    t: float
    ok: bool
    path: str  # the log file
    size_bytes: int  # its size when writing failed
    detail: str


MESSAGE_TYPES: dict[str, type] = {
    cls.__name__: cls
    for cls in (State, ImuSample, MocapPose, PoseMeasurement, Image, Status, Desired, Estimate, Covariance, FixOutcome,
                Command, Event, Failsafe, Recording)
}


def field_names(cls: type) -> tuple[str, ...]:
    return tuple(f.name for f in fields(cls))


def from_dict(cls: type, d: dict):
    """Rebuild a message from its decoded JSON dict (lists become float arrays)."""
    kwargs = {}
    for f in fields(cls):
        val = d[f.name]
        if isinstance(val, list):
            val = np.asarray(val, dtype=float)
        elif isinstance(val, np.ndarray) and val.dtype != np.uint8:
            val = val.astype(float)
        kwargs[f.name] = val
    return cls(**kwargs)
