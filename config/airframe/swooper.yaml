# The Swooper (paper: 598 g, thrust-to-weight 2.8, 3.5 in props, Betaflight F722).
# Keys and units: swooper_rt/hil/airframe.py. How each value was derived: docs/hil.md.
mass_kg: 0.598
thrust_to_weight: 2.8
prop_diameter_in: 3.5
arm_length_m: 0.075
inertia_kgm2: [7.0e-4, 9.0e-4, 1.2e-3]
torque_per_thrust_m: 0.015
max_motor_rpm: 30000
thrust_curve_quadratic: 0.0
motor_time_constant_s: 0.035
motor_idle: 0.055
drag_n_per_mps: [0.15, 0.15, 0.06]
body_size_m: [0.12, 0.08, 0.04]
skid_depth_m: 0.15
skid_spacing_m: 0.15
battery_cells: 4
pid:                       # Betaflight 4.5 defaults P/I/D 45/80/40, 47/84/46, 45/80/0 in SI
  kp: [0.0826, 0.0863, 0.0826]
  ki: [1.12, 1.18, 1.12]
  kd: [0.00121, 0.00139, 0.0]
  iterm_limit: 0.4
  pid_sum_limit: [0.5, 0.5, 0.4]
  airmode: true
  airmode_latch_throttle: 0.25
gripper:
  max_opening_m: 0.12
  finger_length_m: 0.10
  finger_width_m: 0.03
  finger_thickness_m: 0.006
  mount_offset_m: 0.035
  finger_mass_kg: 0.005
  close_time_s: 0.1
  grip_force_n: 8.0
  friction: 1.0
