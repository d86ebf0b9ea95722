# Object set: Table I case A geometry with the foam_block.
name: object_foam_block
description: foam_block at [0.85, 0.05, -0.15] m, yaw 0 deg
object_position_m: [0.85, 0.05, -0.15]
object_yaw_deg: 0
object: foam_block
