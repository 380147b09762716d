# Tabular Q-learning with epsilon-greedy exploration (thesis: epsilon 0.25, alpha 0.1).
defaults:
  - /schema/learner/qlearning@_here_
  - _self_
name: qlearning
gamma: 1.0          # the evaluated objective is the undiscounted episode return (README)
episodes: 4000      # at most; it stops as soon as the value gap is within gap_tolerance
epsilon: 0.25
alpha: 0.1
gap_tolerance: 0.05 # exact value gap of the greedy policy to value iteration
check_every: 500    # episodes between two checks of that gap
allow_gap: false    # past `episodes`: false stops the run with one line, true keeps (warned)
