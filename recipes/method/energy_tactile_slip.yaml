# Ours with the dissipated work: Energy-Tactile whose energy state gains P^D, the friction work at
# the fingertips from a taxel sensor's slip velocity (x in R^11), and whose cost weighs it.
# Needs an env with ("tactile", "slip_velocity"): it selects env=sim_taxels; on hardware, pass
# env=hardware (the hand must send the protocol's slip field).
defaults:
  - energy_tactile
  - override /env@_global_.env: sim_taxels
  - _self_

label: energy_tactile_slip
dissipation: true
dissipation_weight: 1.0  # (P^D / energy_scale)^2 per step, the residual's scale: a firm grasp
                         # dissipates ~5e-5 J per step (cost ~3e-5), a sliding one ~0.07 J (~50)
