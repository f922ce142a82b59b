# Model-free, off-policy: torchrl's SACLoss (twin Q, learned temperature) from a replay buffer of
# every step, with the method's cost as the reward. The same force-only env as algo=ppo: the
# policy chooses F* alone under the planner's force bounds and rate limits; its observation is
# the tactile energy state (per second) over the last `history` steps, the mass reference, the
# nominal command and the force applied last.
name: sac
budget_s: 2500.0      # s of simulated interaction (100 trials of 25 s), all envs together
budget_frames: null   # control steps instead of budget_s (wins when set)
num_envs: 1           # envs stepped together: SerialEnv, or one process each with parallel
parallel: false
frames_per_env: null  # steps per env per iteration (then the updates); null: one trial's
history: 4            # energy states in the observation (CatFrames)
hidden: [64, 64]      # actor and Q MLPs (tanh)
lr: 3.0e-4
minibatch: 256        # steps per gradient step, sampled from the whole buffer
updates_per_step: 1.0 # gradient steps per collected step
buffer_size: 100000   # steps the replay buffer keeps
tau: 0.005            # target Q networks' soft update per gradient step
alpha_init: 0.1       # initial entropy temperature (learned towards torchrl's automatic target); the
                      # scaled reward is O(0.1) per step, so 1.0 would make the entropy term dominate
gamma: 0.99
max_grad_norm: 0.5
init_std: 0.5         # initial spread of the (pre-tanh) requested force, centred on the loop's first force
reward_scale: 0.1     # the loss sees reward x this (metrics and the recording keep the cost's)
loss_penalty: null    # cost per step left when the object is lost; null: effort at planner.force_max
