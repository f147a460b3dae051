# The vision-in-the-loop flight graph: which node runs in which role, in which
# order within a tick, and what each writes.  Both runtimes read it (vitlctl.graph):
# simulated time builds every node and ticks them in this order; in real time the
# `plant` process runs the plant role's nodes and the `fc` process the onboard
# role's, each subscribing to exactly the topics its nodes read and other roles
# write.  The perception node is the one that real time splits: its frames are
# rendered by the `ground` process and estimated by the `instance-k` processes
# (the same per-frame estimator the node runs).  Message types: vitlctl.messages.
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
# writes: the topics a node may publish (checked against the built node); a process subscribes to the
# topics its nodes read from the processes whose nodes write them.
nodes:
  - {name: plant, role: plant, built_from: hardware, writes: [truth]}
  - {name: imu, role: plant, built_from: hardware, writes: [imu]}
  - {name: vicon, role: plant, built_from: hardware, writes: [mocap]}
  - {name: perception, role: onboard, built_from: perception, writes: [fix, events]}
  - {name: mission, role: onboard, built_from: mission, writes: [desired, events]}
  - {name: estimator, role: onboard, built_from: estimator, writes: [estimate, estimate_cov, dkf, events]}
  - {name: failsafe, role: onboard, built_from: failsafe, writes: [failsafe, events]}
  - {name: controller, role: onboard, built_from: controller, writes: [command]}
  - {name: safety, role: onboard, built_from: run, writes: [events]}
