# Sample-based MaxEnt IRL for simulator tasks without a model (highway; docs/method.md):
# importance-weighted background episodes of epsilon-soft policies, Adam on the linear reward.
defaults:
  - /schema/irl/sampled@_here_
  - _self_
name: maxent
gamma: 1.0
optimizer: null             # Adam over the importance-weighted objective
iterations: 1000
tolerance: null
lr: 0.05
l2: 0.5                     # keeps the importance-sampled objective bounded (few background samples)
l2_grid: null
folds: null
absorbing: null
user_policy: null           # the user policy is the task's planner for the recovered reward
planner_gamma: 1.0
seed: 0                     # seeds the background samples
background_per_policy: 20   # episodes per background policy
background_epsilon: 0.3     # uniform-action probability of the background policies
