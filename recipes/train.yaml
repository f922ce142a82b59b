# torchrl-energy train: learn grasp-force control from scratch (the paper's iterative MBRL).
# Select groups and override fields on the command line, e.g.
#   torchrl-energy train task=yrotate_500g method=energy_tactile planner=gradient seed=3 loop.trials=15
#   torchrl-energy train algo=ppo algo.budget_s=5000     # model-free PPO on the same reward
defaults:
  - env: sim
  - task: zlift_900g
  - method: energy_tactile
  - model: fourier
  - planner: cem
  - algo: mbrl
  - _self_

seed: 0
out_dir: runs
run_name: null     # default: <task>_<method>_seed<seed>
resume: null       # a run directory to continue
loop:
  trials: 10
  random_trials: 1
  random_force_min: 2.0
  random_force_max: 12.0
  random_hold: 1.0
  success_trials: 3        # 0: never stop before loop.trials
  loss_floor: true         # after a loss, never below its force x (1 + margin)
  loss_floor_margin: 0.2
log:
  rerun: true
  plots: true
  plot_every_s: 30.0       # s of wall time between redraws of learning.png, and at the end
  progress: true
