# Fourier-featured linear Gaussian model (sparse-spectrum GP).
num_features: 128     # M; 512 matches an exact GP's accuracy, 128 keeps the planner under 10 ms
iterations: 60        # marginal-likelihood Adam steps per refit (after every trial)
learning_rate: 0.05
max_points: 2000
