"""Real-time executor: the flight as separate OS processes on the wall clock, talking over ZeroMQ.

Processes: one per role of the flight graph (``pipelines/vitl.yaml``; ``count``
of them where the role says so), named by the role's ``process``; the nodes are the
same classes simulated time runs.  The default graph's:

``plant``       simulated vehicle, IMU and Vicon at 200 Hz (the stand-in for the
                physical quadrotor and motion capture): ``runs: nodes``, clock-ticked
``ground``      the renderer: renders each grid frame from the latest Vicon pose
                and sends it through the link emulator (WiFi latency, jitter,
                loss) to its estimator instance
``instance-k``  one pose-estimator instance per process, on its share of the
                staggered frames; a frame that arrives while it is busy is dropped
                and counted
``fc``          the flight computer: mission, estimator (DKF), failsafe,
                controller, safety: ``runs: nodes``, ticked by the IMU stream
``recorder``    subscribes to every topic and writes the run's MCAP
supervisor      this process: starts everything, shows live status, restarts a
                dead estimator instance, stops everything at mission end or on
                Ctrl-C, then evaluates the log exactly as simulated time does

All processes share ``time.monotonic()`` (one machine); the run's clock is
``monotonic() - t0`` with ``t0`` chosen by the supervisor.  The pieces:
``vitlctl.runtime.wall`` (endpoints, clock, a process's bus), ``.roles`` (one
function per kind of role), ``.supervisor`` and ``.bench`` (``bench inference``,
``soak``).
"""

from __future__ import annotations

from vitlctl.config.runtime import RealtimeRuntimeConfig


class RealtimeRuntime:
    """Builds nothing itself: ``vitlctl.pipeline`` hands it the typed config to run as processes."""

    def __init__(self, cfg: RealtimeRuntimeConfig):
        self.cfg = cfg
        self.dt_s = cfg.dt_s
