# @package _global_
# The thesis's tie-break question (3.2): two routes of equal length from S to G; route B passes
# the coffee shop `b`, which costs env.cost (δ) more. Sweep δ with `tiebreak cost-sweep`.
defaults:
  - override /personas: two_routes

env:
  name: two_routes
  kind: grid
  map:
    - ". . b . ."
    - "S W W W G"
    - ". . . . ."
  legend:
    ".": {}
    S: {start: true}
    G: {reward: 20.0, terminal: true}
    b: {once: true, cost: "${env.cost}"}   # shop B: a step like any other, plus δ
    W: {wall: true}
  step_penalty: -0.3
  slip: 0.1
  horizon: 20
  features: state
  cost: 0.5                                 # δ: how much more route B costs
