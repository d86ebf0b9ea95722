# Paper: rubber toy 8 x 7 x 12 cm, 41 g (9/10), grasped across its 7 cm side.
name: rubber_toy
shape: box
size_m: [0.08, 0.07, 0.12]
mass_kg: 0.041
friction: 1.0
