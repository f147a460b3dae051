# vitlctl: the composed flight.  Pick an option per group on the command line
# (estimator=truth, controller.kx=[10,10,12], ...) and add a mission with
# +mission=outback.  Defaults fly the simulated vehicle on simulated sensors.
defaults:
  - vitl_schema
  - vehicle: fdcl_quad
  - controller: geometric
  - estimator: dkf
  - runtime: sim
  - hardware: mock
  - perception: tnnmo
  - scheduling: grid
  - renderer: mesh
  - camera: default
  - failsafe: default
  - faults: none
  - _self_

seed: 0

hydra:
  # Missions saved from the GUI: a config folder of the user's (viewer.missions_dir; <dir>/mission/<name>.yaml),
  # searched after conf/ so that +mission=<name> composes them.  Move it with the VITLCTL_MISSIONS_DIR environment
  # variable (a hydra.searchpath=[...] override replaces this list).
  searchpath:
    - file://${oc.env:VITLCTL_MISSIONS_DIR,${oc.env:HOME,''}/.config/vitlctl/missions}
  run:
    dir: runs/${now:%Y-%m-%d}/${now:%H-%M-%S}-${mission.name}
  sweep:
    dir: runs/multirun/${now:%Y-%m-%d}/${now:%H-%M-%S}
    subdir: ${hydra.job.num}
  job:
    chdir: false
  callbacks:
    sweep_summary:
      _target_: vitlctl.sweep.SweepSummary
