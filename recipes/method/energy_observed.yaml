# Baseline: the same abstraction from the privileged object motion (Energy-Observed).
name: energy_observed
energy_scale: 0.01
effort_weight: 0.05
force_scale: 10.0
