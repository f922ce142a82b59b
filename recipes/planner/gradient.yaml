# pMPC by Adam on the force knots through the particle rollouts (warm-started each step).
method: gradient
uncertainty: particles
horizon: 10
particles: 8
knots: 1                # a constant force over the horizon (3: linear through 3 knots)
gradient_steps: 3
learning_rate: 1.0
risk: 0.0
max_force_change: 2.0   # N per step: a grasp released abruptly is lost before the model can react
max_force_decrease: 0.5 # N per step: release slowly, squeeze fast
force_min: 0.5
force_max: 15.0
