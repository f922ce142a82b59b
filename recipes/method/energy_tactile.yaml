# Ours: energy abstraction from tactile sensing + Fourier model + pMPC.
name: energy_tactile
energy_scale: 0.01     # J; an energy residual of this size costs 1 per step (holding: ~0.002 J)
effort_weight: 1.0     # cost of (F*/force_scale)^2 per step: prefer the least force that holds
force_scale: 10.0
