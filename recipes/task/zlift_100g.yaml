# 100 g cuboid, z_lift motion, 25 s target grasp duration.
name: zlift_100g
mass: 0.1
motion: z_lift
duration: 25.0
control_period: 0.1
