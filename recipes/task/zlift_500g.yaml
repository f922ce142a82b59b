# 500 g cuboid, z_lift at its default period and amplitude, 25 s target grasp
# duration. Fields: README.md, "Using it"; e.g. task.motion.period=0.44 task.object.friction=0.5
name: zlift_500g
motion:
  kind: z_lift      # z_lift | xz_circle | y_rotate | mixed
  period: null      # s; null: the kind's default (0.8 / 0.7 / 1.2 s)
  amplitude: null   # m (z_lift, xz_circle) or rad (y_rotate); null: 4 cm / 25 deg
  ramp: 0.8         # s from rest to the full rate (mixed: and back to rest, per segment)
  # mixed only: the segments in order, e.g. [{kind: z_lift, period: 0.5, cycles: 6}, ...];
  # [] = z_lift, xz_circle, y_rotate in turn, ~segment s each, at default period / v, v drawn
  # uniformly from speed_range with seed
  schedule: []
  segment: 4.0      # s
  speed_range: [1.0, 1.5]
  seed: 0
object:
  shape: box        # box | prism | hammer
  size: null        # m; null: the shape's default (box: 4 x 7 x 2.5 cm)
  mass: 0.5         # kg
  friction: 1.0     # sliding friction, object and fingertips
  com_offset: null  # m, [x, y, z] from the grasp centre; null: the shape's own
duration: 25.0
control_period: 0.1
