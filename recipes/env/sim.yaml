# Simulated Shadow Hand (MuJoCo, dm_control task) as a TorchRL env.
name: sim
factory: envs.shadow_hand.env:make_env
sensor: ideal        # ideal | realistic (noise, bias, quantisation of the fingertip sensors)
kwargs: {}
