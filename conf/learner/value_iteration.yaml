# Exact finite-horizon value iteration on the env's tabular model.
defaults:
  - schema_value_iteration
  - _self_
name: value_iteration
gamma: 1.0
