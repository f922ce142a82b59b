# Baseline (Object-Observed): a model of the privileged object state, pMPC maximising the
# object's height (the paper's naive heuristic).
name: object_observed
state_scale: 0.01      # m: 1 cm below the height goal costs 1 per step
height_goal: 0.2       # m above the start, higher than any motion reaches
effort_weight: 1.0
force_scale: 10.0
