# @package _global_
# The thesis's 5x5 grid game (Tripathi 2023, Fig. 4.1). Rewards are paid on arrival.

env:
  name: grid
  kind: grid
  map:
    - "L L L L L"
    - ". . . . ."
    - ". . . B ."
    - ". W + W ."
    - "S . . . G"
  legend:
    ".": {}                                  # plain cell: pays step_penalty
    S: {start: true}
    G: {reward: 20.0, terminal: true}        # goal
    B: {reward: -3.0, terminal: true}        # bomb: terminal failure
    L: {reward: -1.0}                        # lava: not terminal
    "+": {reward: 1.0, once: true}           # bonus between the walls, paid once per episode
    W: {wall: true}
  step_penalty: -0.3                         # reward of arriving in a cell without its own reward
  slip: 0.2                                  # probability of a perpendicular move (0.1 each side)
  horizon: 30                                # steps per episode
  features: state                            # IRL features: one-hot per state (cell x collected)
