# Simulated Shadow Hand whose fingertips are taxel arrays (8 x 6 per pad, envs/shadow_hand/taxels.py):
# the tactile keys come from the arrays, and ("tactile", "slip_velocity") joins them. The same
# physics as env=sim. On any sim env: +env.kwargs.taxels=true, or a map of TaxelConfig fields
# (e.g. +env.kwargs.taxels="{pitch: 0.0025}").
name: sim_taxels
factory: envs.shadow_hand.env:make_env
sensor: ideal        # ideal | realistic (noise, bias, quantisation; with taxels also of the slip)
kwargs:
  taxels: true
