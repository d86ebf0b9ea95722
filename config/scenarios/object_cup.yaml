# Object set: Table I case A geometry with the cup.
name: object_cup
description: cup at [0.85, 0.05, -0.15] m, yaw 0 deg
object_position_m: [0.85, 0.05, -0.15]
object_yaw_deg: 0
object: cup
