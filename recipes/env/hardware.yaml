# A hand behind a hand server (envs/hardware/PROTOCOL.md): a real hand's driver, or
# `torchrl-energy serve sim|replay ...` started separately. The task's mass is the weighed
# object's (evaluation only). Set the address and the hand description of your setup.
name: hardware
factory: envs.hardware.env:make_env
sensor: ideal        # ignored: a real hand's sensors are what they are
kwargs:
  truth: true        # false: no ground truth at all (no weighed mass; sim server --no-truth)
  taxels: false      # true: require the hand to send its fingertips' slip velocity (protocol
                     # version 2); the env emits ("tactile", "slip_velocity") whenever it does
  address: tcp://127.0.0.1:5555
  hand: shadow       # envs/hardware/hands/<hand>.yaml, or a path to a description
  timeout: 2.0       # s per command before a resend
  reset_timeout: 30.0
  retries: 2
