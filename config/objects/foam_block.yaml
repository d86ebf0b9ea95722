# The paper's main object: foam block 2 x 8 x 14 cm, 7 g (grasped across its 2 cm side).
name: foam_block
shape: box
size_m: [0.08, 0.02, 0.14]
mass_kg: 0.007
friction: 0.9
