# @package _global_
# The thesis's driving task (Tripathi 2023, 4.2): highway-env's highway-fast-v0 with control
# noise on every vehicle. Selecting it also selects its driver personas.
defaults:
  - override /personas: highway

env:
  name: highway
  kind: highway
  highway:                         # highway-env's own config dict (over highway-fast-v0's)
    lanes_count: 3
    vehicles_count: 20
    duration: 30                   # s per episode
    policy_frequency: 1            # Hz decisions
    simulation_frequency: 5        # Hz integration
  noise:
    accel_std: 0.5                 # m/s^2, every vehicle, every simulation frame
    steering_std: 0.01             # rad
  reward:                          # true reward: signed weights of named terms
    speed: 1.0                     # forward speed mapped from speed_range to [0, 1]
    distance: -1.0                 # shortfall of the gap ahead below the safe gap
    lane_change: -0.2              # per lane change
    collision: -10.0               # on crash
    completion: 10.0               # the full 30 s without a collision
    speed_range: [20.0, 30.0]      # m/s
    safe_distance: 10.0            # m
    safe_time_gap: 1.5             # s
  features:                        # normalisation of the 9 IRL features phi
    max_gap: 100.0                 # m
    speed_range: [25.0, 30.0]      # m/s
    speed_decay: 10.0              # m/s
    max_heading: 0.2               # rad
