# Baseline on the dynamic tier: the best single fixed force, 14 N (the F* of the 1 N grid that
# maximises the mean grasp duration over the tier's pairs; benchmarks/fixed_force.py --tier dynamic).
name: fixed_force
label: fixed_force_14n
fixed_force: 14.0
