# @package _global_
# gymnasium's CliffWalking-v1, slippery (intended move and the two perpendicular ones 1/3 each),
# read from its transition table: -1 per step, -100 and back to the start for a step into the
# cliff (a transition reward, not an arrival one). Selecting it also selects its personas.
defaults:
  - override /personas: cliff_walking

env:
  name: cliff_walking
  kind: toytext
  id: CliffWalking-v1
  kwargs: {is_slippery: true}
  horizon: 100                      # steps per episode (the env registers no time limit)
  features: state                   # IRL features: one-hot per model state
  failure: {reward_at_most: -100}   # a step into the cliff
