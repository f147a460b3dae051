# The flight graph of the lab's vehicle (hardware=lab): the vision-in-the-loop graph of vitl.yaml with the
# lab's devices where the simulated plant stands.  Real time only (the devices run on the wall clock).
# What differs from vitl.yaml:
#   mocap    the motion capture (hardware.mocap) on the ground PC, and the vehicle's state from it as /truth
#            (vitlctl_lab.truth: what the safety checks stop on and the figures are measured against)
#   sensors  the VN-100 (hardware.imu) on the vehicle: its own process, whose /imu samples tick the flight
#            computer as the simulated IMU's do
#   motors   the flight computer's commands to the autopilot (hardware.motors), in the flight computer's
#            process; it arms only once the preflight check has passed on the vehicle (run.preflight)
# Message types: vitlctl.messages.
name: vitl_lab
roles:
  mocap:
    about: the lab's motion capture and the vehicle's state from it (the safety pilot's view)
    process: mocap
    runs: nodes
    ticked_by: clock
    machine: ground
    rt_priority: 20
  ground:
    about: renders each grid frame over the ship scene from the latest motion-capture pose; the WiFi link
    process: ground
    runs: ground
    machine: ground
  instance:
    about: one estimator instance on its share of the staggered frames (scheduling.instances of them)
    process: instance
    runs: instance
    count: scheduling.instances
    machine: onboard
  sensors:
    about: the vehicle's IMU on its serial line
    process: imu
    runs: nodes
    ticked_by: clock
    machine: onboard
    rt_priority: 20
  onboard:
    about: the flight computer (estimator, failsafe, controller, mission, safety) and the motor output, ticked by each IMU sample
    process: fc
    runs: nodes
    ticked_by: imu
    machine: onboard
    rt_priority: 20
  recorder:
    about: every topic of every process into the run's MCAP
    process: recorder
    runs: recorder
    machine: ground
    nice: 10
topics:
  truth: State
  imu: ImuSample
  mocap: MocapPose
  desired: Desired
  estimate: Estimate
  command: Command
  fix: PoseMeasurement
  dkf: FixOutcome
  estimate_cov: Covariance
  failsafe: Failsafe
  events: Event
  recording: Recording
nodes:
  - {name: vicon, role: mocap, built_from: hardware, writes: [mocap]}
  - {name: plant, role: mocap, built_from: hardware, writes: [truth]}
  - {name: imu, role: sensors, built_from: hardware, writes: [imu]}
  - {name: perception, role: onboard, built_from: perception, writes: [fix, events], runs_as: [ground, instance]}
  - {name: mission, role: onboard, built_from: mission, writes: [desired, events]}
  - {name: estimator, role: onboard, built_from: estimator, writes: [estimate, estimate_cov, dkf, events]}
  - {name: failsafe, role: onboard, built_from: failsafe, writes: [failsafe, events]}
  - {name: controller, role: onboard, built_from: controller, writes: [command]}
  - {name: motors, role: onboard, built_from: hardware, writes: [events]}
  - {name: safety, role: onboard, built_from: run, writes: [events]}
  - {name: recorder, role: recorder, built_from: recorder, writes: [recording, events]}
