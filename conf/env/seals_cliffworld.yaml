# @package _global_
# seals' CliffWorld7x4-v0 (pip install 'tiebreak[seals]'), read from its TabularModelPOMDP
# matrices: a 4x7 grid, start (0,0) and goal (0,6) at the ends of the cliff row 0; diagonal
# moves, and a 30 % wind blows the walker one more row towards the cliff. seals pays the reward of
# the state being LEFT: -1 for a plain cell, -10 for a cliff cell, +10 for the goal, which does
# not end the episode (staying there pays +10 a step). Cells are "row,col" or "s<index>".
defaults:
  - override /personas: seals_cliffworld

env:
  name: seals_cliffworld
  kind: tabular_model
  id: seals/CliffWorld7x4-v0
  kwargs: {}
  horizon: null                     # null: the env's own (9 steps)
  features: state                   # IRL features: one-hot per state
  failure: {reward_at_most: -10}    # a step out of a cliff cell (paid on leaving it)
