# pMPC with the cross-entropy method over a constant force, 8 posterior-weight particles.
method: cem
uncertainty: particles
horizon: 10
particles: 8
candidates: 64
elites: 8
iterations: 4
knots: 1                # a constant force over the horizon (3: linear through 3 knots)
risk: 0.0
max_force_change: 2.0   # N per step: a grasp released abruptly is lost before the model can react
max_force_decrease: 0.5 # N per step: release slowly, squeeze fast
force_min: 0.5
force_max: 15.0
