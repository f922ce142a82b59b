# 100 g cuboid, xz_circle motion, 25 s target grasp duration.
name: xzcircle_100g
mass: 0.1
motion: xz_circle
duration: 25.0
control_period: 0.1
