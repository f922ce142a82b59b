# Baseline (Interaction-Observed): a model of the object's displacement relative to the grasp
# centroid (privileged), pMPC minimising it: the full-observability upper bound.
name: interaction_observed
state_scale: 0.001     # m: 1 mm of slip costs 1 per step
effort_weight: 1.0
force_scale: 10.0
