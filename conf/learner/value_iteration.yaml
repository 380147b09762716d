# Exact finite-horizon value iteration on the env's tabular model.
name: value_iteration
gamma: 1.0
