"""State estimation around the pure core: the delayed Kalman filter's stateful wrapper and its benchmark."""

from vitlctl.estimation.dkf import MODES, REJECTION_CLASSES, DelayedKalmanFilter, FuseOutcome

__all__ = ["MODES", "REJECTION_CLASSES", "DelayedKalmanFilter", "FuseOutcome"]
