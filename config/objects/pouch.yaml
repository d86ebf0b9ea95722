# Paper: pouch 19 x 6.5 x 15 cm, 90 g (8/10), grasped across its 6.5 cm side.
name: pouch
shape: box
size_m: [0.19, 0.065, 0.15]
mass_kg: 0.090
friction: 0.8
