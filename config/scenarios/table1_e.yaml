# Paper Table I case E (real flights: 3/5, 1.41 m/s).
# Object centre relative to the hover pose at policy start, in its yaw frame.
name: table1_e
description: Table I case E, foam block at [1.05, 0.7, -0.4] m, yaw 40 deg
object_position_m: [1.05, 0.70, -0.40]
object_yaw_deg: 40
object: foam_block
