"""The operator's web GUI (viser): mission planning, live monitoring and replay.

Modules, from pure to side-effecting:

* ``planning`` - mission plan -> preview polyline, plan checks, mission overlay text (pure)
* ``timeline`` - replay time -> sample index, replay clock (pure)
* ``telemetry`` - the flight's messages (live) or its log's arrays (replay) as decimated
  series, and the ``Snapshot`` of everything shown at one time (pure, numpy only)
* ``tap`` - the bounded buffer between the flight loop and the GUI thread
* ``missions`` - mission configs on disk: list, compose with parameters, save
* ``scene`` - the 3D scene (ship mesh and splats, frames, trails, fixes, camera frustum)
* ``panels`` - live panel and uplot time series
* ``runner`` - flights started from the GUI, in a background thread
* ``app`` - the viser server that wires all of the above, live or replaying
* ``cli`` - ``vitlctl gui`` and the ``vitlctl fly ... gui=true`` hook

Importing the package is light (``config`` is imported by the config schema);
viser is imported only by the modules that draw.
"""
