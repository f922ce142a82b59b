# Model-free: torchrl's ClipPPOLoss + GAE with the method's cost as the reward. The policy
# chooses F* alone (the motion stays nominal) under the planner's force bounds and rate limits
# (planner.force_min / force_max / max_force_change / max_force_decrease); its observation is the
# tactile energy state (per second) over the last `history` steps, the mass reference, the
# nominal command and the force applied last.
name: ppo
budget_s: 2500.0      # s of simulated interaction (100 trials of 25 s), all envs together
budget_frames: null   # control steps instead of budget_s (wins when set)
num_envs: 1           # envs stepped together: SerialEnv, or one process each with parallel
parallel: false
frames_per_env: null  # steps per env per iteration; null: one trial's (task.duration)
history: 4            # energy states in the observation (CatFrames)
hidden: [64, 64]      # actor and critic MLPs (tanh)
lr: 3.0e-4
epochs: 10            # passes over each batch, minibatches of `minibatch` steps
minibatch: 64
gamma: 0.99
lmbda: 0.95           # GAE
clip_epsilon: 0.2
entropy_coeff: 1.0e-3
critic_coeff: 1.0
max_grad_norm: 0.5
init_std: 0.5         # initial spread of the (pre-tanh) requested force, centred on the loop's first force
reward_scale: 0.1     # the loss sees reward x this (metrics and the recording keep the cost's)
loss_penalty: null    # cost per step left when the object is lost; null: effort at planner.force_max
