# Deep MaxEnt IRL (Wulfmeier et al. 2016; thesis Algorithm 1): features -> sigmoid MLP -> reward,
# the same exact soft value iteration and visitation passes as irl=maxent.
defaults:
  - /schema/irl/deep_maxent@_here_
  - _self_
name: deep_maxent
gamma: 1.0
iterations: 300
lr: 0.05
hidden: [32]          # two fully-connected layers (features->32, 32->1) with a sigmoid between
weight_decay: 1.0e-4
patience: null        # early stopping: steps without improvement of the objective
seed: 0
planner_gamma: 1.0
user_policy: mode    # mode: the fitted MaxEnt model's most likely action | greedy: hard planner
background_per_policy: 20   # simulator tasks: episodes per background policy
background_epsilon: 0.3     # simulator tasks: uniform-action probability of those policies
