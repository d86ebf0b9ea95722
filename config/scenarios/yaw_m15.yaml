# Yaw sweep (the paper's Fig. 5): Table I case A with the object turned by -15 deg.
name: yaw_m15
description: foam block at [0.85, 0.05, -0.15] m, relative yaw -15 deg
object_position_m: [0.85, 0.05, -0.15]
object_yaw_deg: -15
object: foam_block
