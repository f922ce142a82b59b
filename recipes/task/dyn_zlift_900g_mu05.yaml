# Dynamic tier: 900 g cuboid, friction 0.5, Z-lift 2 cm at 0.3 s (peak centroid
# acceleration 8.8 m/s^2 nominal, 7.3 as executed at 10 Hz; peak speed 0.42 m/s).
# Frozen from the fixed-force analysis alone (benchmarks/fixed_force.py --tier dynamic;
# docs/RESULTS.md, "Dynamic tier"), before any learning method ran on it.
name: dyn_zlift_900g_mu05
motion:
  kind: z_lift
  period: 0.3
  amplitude: 0.02
  ramp: 0.8
  schedule: []
  segment: 4.0
  speed_range: [1.0, 1.5]
  seed: 0
object:
  shape: box
  size: null
  mass: 0.9
  friction: 0.5
  com_offset: null
duration: 25.0
control_period: 0.1
