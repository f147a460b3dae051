"""The one place that defines vitlctl's frames, axes, units and rotation convention.

Frames
------
``W``  world / Vicon frame of the lab.  z up (gravity is ``-G * e3``), x and y on
       the floor as the motion-capture system was calibrated.
``S``  ship frame.  Origin at the centre of the landing spot on the flight deck,
       x toward the bow, y to port, z up.  Missions, the DKF, the controller and
       every evaluation figure are expressed in ``S``.  In the lab the ship is
       virtual: ``T_WS`` (config ``ship.pose_in_world``) places it in the hall, so
       the lab floor is the flight deck.
``B``  body frame, origin at the centre of mass: x forward, y left, z up (FLU);
       rotor thrust acts along ``+b3``.
``M``  marker frame, the rigid body Vicon tracks; ``T_BM`` is its calibrated
       offset from the body (config ``hardware.vicon.marker_offset_m``).
``C``  camera frame, OpenCV convention: x right, y down, z along the optical
       axis; ``T_BC`` is the body-from-camera extrinsic.

Conventions
-----------
* ``R_ab`` maps vectors from frame ``b`` into frame ``a``: ``v_a = R_ab @ v_b``.
  ``p_ab`` is the origin of ``b`` expressed in ``a``.  A pose ``T_ab = (R_ab, p_ab)``
  maps points: ``p_a = R_ab @ p_b + p_ab``.
* The state's attitude ``R`` is ``R_SB`` (body to ship), position ``x`` is
  ``p_SB`` and velocity ``v`` is its rate in ``S``; angular velocity ``omega``
  is expressed in ``B``.
* Attitude errors and covariances use right (body-side) perturbations,
  ``R = R_hat @ exp(xi)``, and ``||log(R_a^T R_b)||`` as the attitude error.
* Quaternions are scalar-first ``(w, x, y, z)``.
* SI units throughout: metres, seconds, radians (degrees only in config names
  ending ``_deg`` and in printed tables), newtons, kilograms.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from vitlctl.core import so3

G = 9.81
"""Gravitational acceleration [m/s^2]; gravity is ``-G * e3`` in W and S."""

E3 = np.array([0.0, 0.0, 1.0])


@dataclass(frozen=True)
class Pose:
    """A rigid transform ``T_ab``: rotation ``R_ab`` and translation ``p_ab``."""

    R: np.ndarray
    p: np.ndarray

    @staticmethod
    def identity() -> "Pose":
        return Pose(np.eye(3), np.zeros(3))

    @staticmethod
    def from_xyz_rpy_deg(xyz, rpy_deg) -> "Pose":
        roll, pitch, yaw = np.deg2rad(np.asarray(rpy_deg, dtype=float))
        return Pose(so3.from_rpy(roll, pitch, yaw), np.asarray(xyz, dtype=float).copy())

    def compose(self, other: "Pose") -> "Pose":
        """``T_ab.compose(T_bc) = T_ac``."""
        return Pose(self.R @ other.R, self.R @ other.p + self.p)

    def inverse(self) -> "Pose":
        """``T_ab.inverse() = T_ba``."""
        return Pose(self.R.T, -self.R.T @ self.p)

    def apply(self, points: np.ndarray) -> np.ndarray:
        """Map points (..., 3) given in ``b`` into ``a``."""
        return np.asarray(points) @ self.R.T + self.p


def camera_rotation_forward(pitch_down_deg: float) -> np.ndarray:
    """``R_BC`` of a camera looking along body +x, tilted down by ``pitch_down_deg``.

    With zero tilt the OpenCV camera axes are: z_C = x_B, x_C = -y_B, y_C = -z_B.
    """
    base = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
    tilt = so3.from_rpy(0.0, np.deg2rad(pitch_down_deg), 0.0)  # pitch about body y: nose down
    return tilt @ base
