# Exact finite-horizon value iteration on the env's tabular model.
defaults:
  - /schema/learner/value_iteration@_here_
  - _self_
name: value_iteration
gamma: 1.0
