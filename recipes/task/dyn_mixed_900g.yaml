# Dynamic tier: 900 g cuboid, friction 1, a motion that changes within the trial: Z-lift,
# XZ-circle and Y-rotate in turn, each at two speeds (every segment ends at rest and the next
# starts from it; ~3.5-4 s each, 22.7 s in all, then the schedule repeats). No constant F* is
# right for all of it. Frozen from the fixed-force analysis alone (benchmarks/fixed_force.py
# --tier dynamic; docs/RESULTS.md, "Dynamic tier"), before any learning method ran on it.
name: dyn_mixed_900g
motion:
  kind: mixed
  period: null
  amplitude: null
  ramp: 0.8
  schedule:
    - {kind: z_lift, period: 0.45, amplitude: 0.02, cycles: 6}
    - {kind: xz_circle, period: 0.3, amplitude: 0.02, cycles: 10}
    - {kind: y_rotate, period: 1.0, amplitude: 0.43633, cycles: 3}
    - {kind: z_lift, period: 0.3, amplitude: 0.02, cycles: 10}
    - {kind: xz_circle, period: 0.4, amplitude: 0.02, cycles: 8}
    - {kind: y_rotate, period: 0.37, amplitude: 0.17453, cycles: 8}
  segment: 4.0
  speed_range: [1.0, 1.5]
  seed: 0
object:
  shape: box
  size: null
  mass: 0.9
  friction: 1.0
  com_offset: null
duration: 25.0
control_period: 0.1
