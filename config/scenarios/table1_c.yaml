# Paper Table I case C (real flights: 4/5, 0.92 m/s).
# Object centre relative to the hover pose at policy start, in its yaw frame.
name: table1_c
description: Table I case C, foam block at [0.75, 0.15, -0.2] m, yaw 20 deg
object_position_m: [0.75, 0.15, -0.20]
object_yaw_deg: 20
object: foam_block
