# Baseline: a constant grasp force (no learning).
name: fixed_force
fixed_force: 5.0
