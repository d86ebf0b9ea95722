# Paper Table I case A (real flights: 5/5, 0.91 m/s).
# Object centre relative to the hover pose at policy start, in its yaw frame.
name: table1_a
description: Table I case A, foam block at [0.85, 0.05, -0.15] m, yaw 0 deg
object_position_m: [0.85, 0.05, -0.15]
object_yaw_deg: 0
object: foam_block
