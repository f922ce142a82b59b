# Baseline: the same abstraction from the privileged object motion (Energy-Observed).
name: energy_observed
energy_scale: 0.01     # J; an energy residual of this size costs 1 per step (holding: ~0.002 J)
effort_weight: 1.0     # cost of (F*/force_scale)^2 per step: prefer the least force that holds
force_scale: 10.0
dissipation: false      # true: append the dissipated work P^D (J, from a taxel sensor's slip
                        # velocity) to the energy state: 11 entries for the model and planner
dissipation_weight: 0.0 # cost of (P^D/energy_scale)^2 per step (needs dissipation: true)
