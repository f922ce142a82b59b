# Simulated Shadow Hand with the realistic fingertip sensor model.
name: sim_realistic
factory: envs.shadow_hand.env:make_env
sensor: realistic
kwargs: {}
