# 900 g cuboid, xz_circle motion, 25 s target grasp duration.
name: xzcircle_900g
mass: 0.9
motion: xz_circle
duration: 25.0
control_period: 0.1
