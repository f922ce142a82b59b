"""World models: the Fourier-featured linear Gaussian model and its torchrl model env."""

from torchrl_energy.models.fourier import FourierGaussianModel

__all__ = ["FourierGaussianModel"]
