# Default scenario: Table I case A (foam block 0.85 m ahead, 0.05 m left, 0.15 m below).
# Every key is documented in docs/hil.md; all but the object position may be left out.
name: default
description: Table I case A with the twin's nominal parameters
object_position_m: [0.85, 0.05, -0.15]
object_yaw_deg: 0
object: foam_block
terminal_m: null          # null: mission.terminal_offset_m
hover_xy_m: [0.0, 0.0]
hover_yaw_deg: 0
table_size_m: [0.4, 0.4]
perturbations:
  mass_factor: 1.0
  thrust_gain_factor: 1.0
  command_latency_s: null   # null: hil.command_latency_s
  mocap_noise_m: null       # null: hil.mocap_noise_m
  mocap_latency_s: null
  battery_sag_per_min: null
  mocap_dropouts: []        # e.g. [{body: drone, start_s: 6.0, end_s: 6.2}]
