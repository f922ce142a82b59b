# Dynamic tier: the paper's 320 g trapezoidal prism, gripped on its 15 deg sloped faces (the
# squeeze pushes it down), friction 1, XZ-circle r 2 cm at 0.3 s (peak centroid acceleration
# 8.8 m/s^2 nominal, 7.3 as executed at 10 Hz).
# Frozen from the fixed-force analysis alone (benchmarks/fixed_force.py --tier dynamic;
# docs/RESULTS.md, "Dynamic tier"), before any learning method ran on it.
name: dyn_prism_xzcircle
motion:
  kind: xz_circle
  period: 0.3
  amplitude: 0.02
  ramp: 0.8
  schedule: []
  segment: 4.0
  speed_range: [1.0, 1.5]
  seed: 0
object:
  shape: prism
  size: null
  mass: 0.32
  friction: 1.0
  com_offset: null
duration: 25.0
control_period: 0.1
