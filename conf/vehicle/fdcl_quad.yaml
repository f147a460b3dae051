# FDCL (George Washington University) lab quadrotor, the vehicle of the paper.
# Mass, inertia, arm length and torque/thrust ratio: FDCL's uav_simulator
# (fdcl-gwu/uav_simulator, fdcl_uav/control.py: m = 1.95 kg, J = diag(0.02,
# 0.02, 0.04), l = 0.23 m, c_tf = 0.0135 m, "+" rotor layout).  Rotor figures:
# T-Motor 700KV on 4S (14.8 V) with 11-inch MS1101 props, about 1.3 kgf per
# rotor at full throttle near 920 rad/s -> thrust_coeff = 12.5 N / 920^2;
# hover at ~570 rad/s.  Motor lag 0.03 s is typical of this motor/prop size
# (an estimate, not a measurement of the lab's ESCs).
defaults:
  - /schema/vehicle/quadrotor@_here_
  - _self_

name: fdcl_quad
mass_kg: 1.95
inertia_kgm2: [0.02, 0.02, 0.04]
frame: plus
arm_length_m: 0.23
thrust_coeff: 1.48e-5
torque_to_thrust_m: 0.0135
motor_tau_s: 0.03
rotor_speed_min_rad_s: 0.0
rotor_speed_max_rad_s: 920.0
drag_coeff_ns_per_m: 0.0
gear_height_m: 0.1
marker_offset_m: [0.0, 0.0, 0.08]
