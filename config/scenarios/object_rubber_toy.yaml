# Object set: Table I case A geometry with the rubber_toy.
name: object_rubber_toy
description: rubber_toy at [0.85, 0.05, -0.15] m, yaw 0 deg
object_position_m: [0.85, 0.05, -0.15]
object_yaw_deg: 0
object: rubber_toy
