# The hardware env against a sim server it starts itself on a free loopback port: the whole
# hardware path (protocol, kinematics, safety layer) with the simulated Shadow Hand behind it.
name: hardware_sim
factory: envs.hardware.env:make_env
sensor: ideal        # the sim server's fingertip sensor model: ideal | realistic
kwargs:
  truth: true        # false: no ground truth at all (no weighed mass; sim server --no-truth)
  taxels: false      # true: the sim hand's fingertips are taxel arrays (serve sim --taxels), and
                     # the env emits their slip velocity ("tactile", "slip_velocity")
  hand: shadow
  spawn: sim
  server_args: []    # extra `torchrl-energy serve sim` options, e.g. ["--record", "runs/rec"]
  timeout: 5.0
  reset_timeout: 60.0
  retries: 2
