# 900 g cuboid, y_rotate motion, 25 s target grasp duration.
name: yrotate_900g
mass: 0.9
motion: y_rotate
duration: 25.0
control_period: 0.1
