# Dynamic tier: a 350 g hammer held by its handle, centre of mass 7.8 cm below the grasp (in the
# head), friction 1, XZ-circle r 2 cm at 0.35 s (peak centroid acceleration 6.4 m/s^2 nominal,
# 5.6 as executed at 10 Hz): at 0.3 s no grasp up to 15 N held its swinging head for 25 s.
# Frozen from the fixed-force analysis alone (benchmarks/fixed_force.py --tier dynamic;
# docs/RESULTS.md, "Dynamic tier"), before any learning method ran on it.
name: dyn_hammer_xzcircle
motion:
  kind: xz_circle
  period: 0.35
  amplitude: 0.02
  ramp: 0.8
  schedule: []
  segment: 4.0
  speed_range: [1.0, 1.5]
  seed: 0
object:
  shape: hammer
  size: null
  mass: 0.35
  friction: 1.0
  com_offset: null
duration: 25.0
control_period: 0.1
