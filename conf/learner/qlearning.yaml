# Tabular Q-learning with epsilon-greedy exploration (thesis: epsilon 0.25, alpha 0.1).
name: qlearning
gamma: 1.0          # the evaluated objective is the undiscounted episode return (README)
episodes: 4000
epsilon: 0.25
alpha: 0.1
gap_tolerance: 0.05
