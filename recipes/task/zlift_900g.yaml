# 900 g cuboid, z_lift motion, 25 s target grasp duration.
name: zlift_900g
mass: 0.9
motion: z_lift
duration: 25.0
control_period: 0.1
