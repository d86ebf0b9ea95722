# Paper: paper cup 7.5 x 7.5 x 8.5 cm, 5 g (9/10 grasps).
name: cup
shape: cylinder
size_m: [0.075, 0.075, 0.085]
mass_kg: 0.005
friction: 0.6
