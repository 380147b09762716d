# @package _global_
# scale=smoke with irl=deep_maxent (highway): few background episodes, a short fit.
irl:
  iterations: 200
  background_per_policy: 3
