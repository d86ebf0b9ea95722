# Paper Table I case D (real flights: 4/5, 1.53 m/s).
# Object centre relative to the hover pose at policy start, in its yaw frame.
name: table1_d
description: Table I case D, foam block at [1.2, -0.5, -0.3] m, yaw -40 deg
object_position_m: [1.20, -0.50, -0.30]
object_yaw_deg: -40
object: foam_block
