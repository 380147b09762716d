# @package _global_
# gymnasium's Taxi-v4, read from its transition table: 500 states (taxi cell on the 5x5 map,
# passenger at R G Y B or aboard, destination), 6 actions; -1 per step, +20 for the drop-off at
# the destination (ends the episode), -10 for an illegal pickup or drop-off. Its 7x11 drawing is
# not one cell per state: preference tokens are env states "s<index>", index
# ((row * 5 + col) * 5 + passenger) * 4 + destination. Selecting it also selects its personas.
defaults:
  - override /personas: taxi

env:
  name: taxi
  kind: toytext
  id: Taxi-v4
  kwargs: {}
  horizon: 200                      # Taxi-v4's own time limit
  features: factored                # IRL features: one-hot over the state index's digit groups
  factors:
    radix: [5, 5, 5, 4]             # taxi row, taxi column, passenger (R G Y B; 4 aboard), destination
    groups: [[0, 1, 2]]             # taxi cell x passenger (125 weights), and the shadow arrivals
  failure: {reward_at_most: -10}    # an illegal pickup or drop-off
