# The vision-in-the-loop flight graph: which node runs in which role, in which
# order within a tick, and what each writes.  Both runtimes read it (vitlctl.graph):
# simulated time builds every node and ticks them in this order; in real time each
# role is a process (or `count` of them), which runs the role's nodes (`runs: nodes`,
# ticked by the wall clock or by each IMU sample it receives) or one of the runtime's
# own services (the ground's renderer, an estimator instance, the recorder), and
# subscribes to exactly the topics its nodes read and other roles write.  The
# perception node is the one that real time splits (`runs_as`): its frames are
# rendered by the ground process and estimated by the instance processes (the same
# per-frame estimator the node runs).  Change a role here and the processes change.
# Scheduling: the 200 Hz loops (plant, flight computer) run SCHED_FIFO at
# rt_priority where the OS grants it (root or CAP_SYS_NICE, as on a lab's
# onboard computer; else normal scheduling, reported as rt_priority 0 in their
# status); the recorder is niced (nice: it only buffers and writes) so that it
# yields the CPU to the others where they share a machine.
# Message types: vitlctl.messages.
name: vitl
roles:
  plant:
    about: the vehicle and its sensors (the physical quadrotor and motion capture in the lab)
    process: plant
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
  onboard:
    about: the flight computer (estimator, failsafe, controller, mission, safety), ticked by each IMU sample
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
# writes: the topics a node may publish (checked against the built node); a process subscribes to the
# topics its nodes read from the processes whose nodes write them.  runs_as: the roles that do the
# node's work in real time (the last of them publishes its writes).
nodes:
  - {name: plant, role: plant, built_from: hardware, writes: [truth]}
  - {name: imu, role: plant, built_from: hardware, writes: [imu]}
  - {name: vicon, role: plant, built_from: hardware, writes: [mocap]}
  - {name: perception, role: onboard, built_from: perception, writes: [fix, events], runs_as: [ground, instance]}
  - {name: mission, role: onboard, built_from: mission, writes: [desired, events]}
  - {name: estimator, role: onboard, built_from: estimator, writes: [estimate, estimate_cov, dkf, events]}
  - {name: failsafe, role: onboard, built_from: failsafe, writes: [failsafe, events]}
  - {name: controller, role: onboard, built_from: controller, writes: [command]}
  - {name: safety, role: onboard, built_from: run, writes: [events]}
  - {name: recorder, role: recorder, built_from: recorder, writes: [recording, events]}
