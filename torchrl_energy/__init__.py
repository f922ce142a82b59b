"""torchrl-energy."""
