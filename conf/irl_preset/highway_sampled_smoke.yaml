# @package _global_
# scale=smoke on env=highway with irl=sampled: few background episodes, a short fit.
irl:
  iterations: 200
  background_per_policy: 3
