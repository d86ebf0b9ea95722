# Paper Table I case B (real flights: 5/5, 1.16 m/s).
# Object centre relative to the hover pose at policy start, in its yaw frame.
name: table1_b
description: Table I case B, foam block at [0.95, -0.1, -0.15] m, yaw -20 deg
object_position_m: [0.95, -0.10, -0.15]
object_yaw_deg: -20
object: foam_block
