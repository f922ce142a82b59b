# 500 g cuboid, y_rotate motion, 25 s target grasp duration.
name: yrotate_500g
mass: 0.5
motion: y_rotate
duration: 25.0
control_period: 0.1
