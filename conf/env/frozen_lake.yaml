# @package _global_
# gymnasium's FrozenLake-v1 4x4, slippery (1/3 each of the intended and perpendicular moves),
# read from its transition table: 1 on reaching the goal, 0 otherwise; holes end the episode.
# env.kwargs.map_name=8x8 selects the 8x8 map (raise env.horizon to 200 there).
defaults:
  - override /personas: frozen_lake

env:
  name: frozen_lake
  kind: toytext
  id: FrozenLake-v1
  kwargs: {map_name: 4x4, is_slippery: true}
  horizon: 100                              # FrozenLake-v1's own time limit on 4x4
  features: state
  failure: {terminal_reward_at_most: 0.0}   # falling into a hole
