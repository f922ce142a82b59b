# Fourier-featured linear Gaussian model (sparse-spectrum GP).
num_features: 128     # M: the planner's cost grows with it; 512 was no more accurate here
iterations: 60        # marginal-likelihood Adam steps per refit (after every trial)
learning_rate: 0.05
max_points: 2000
clip_quantile: 0.01   # energy states are clipped to [q, 1 - q] of the data before a fit
spectral: iid         # spectral points: iid Gaussian, orthogonal or sobol (the same kernel)
learn_frequencies: false  # true: fit the spectral points with the lengthscales (SSGP)
calibration_folds: 0  # >= 2: widen the predictive spread by blocked cross-validation
residual_points: 128  # inducing points returning the variance to the prior away from the data
