# @package _global_
# scale=smoke with irl=sampled (highway): few background episodes, a short fit.
irl:
  iterations: 200
  background_per_policy: 3
