# pMPC with the cross-entropy method over a constant force, 8 posterior-weight particles.
method: cem
uncertainty: particles
horizon: 10
particles: 8
candidates: 16          # knots: 1 searches one force in a rate-limited interval (2.5 N wide):
elites: 4               # 64 x 4 (top 8) chose the same expected cost (benchmarks/planner.py
iterations: 2           # budget_cost_ratio) at 8x the rollouts
knots: 1                # a constant force over the horizon (3: linear through 3 knots)
risk: 0.0
max_force_change: 2.0   # N per step: a grasp released abruptly is lost before the model can react
max_force_decrease: 0.5 # N per step: release slowly, squeeze fast
force_min: 0.5
force_max: 15.0
