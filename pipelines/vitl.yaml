# The vision-in-the-loop process graph: which node runs in which role, in which
# order within a tick, and what each exchanges.  Both runtimes read it: the
# simulated-time executor ticks the nodes in this order; the real-time runtime
# starts one process per role and routes the topics that cross roles over the
# transport.  Message types are the names in vitlctl.messages.
name: vitl
roles:
  plant: the vehicle and its sensors (the physical quadrotor and motion capture in the lab)
  onboard: the flight computer (estimator, failsafe, controller, mission, safety)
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
  failsafe: Event
  events: Event
nodes:
  - {name: plant, role: plant, built_from: hardware}
  - {name: imu, role: plant, built_from: hardware}
  - {name: vicon, role: plant, built_from: hardware}
  - {name: perception, role: onboard, built_from: perception}
  - {name: mission, role: onboard, built_from: mission}
  - {name: estimator, role: onboard, built_from: estimator}
  - {name: failsafe, role: onboard, built_from: failsafe}
  - {name: controller, role: onboard, built_from: controller}
  - {name: safety, role: onboard, built_from: run}
