# @package _global_
# A small, fast configuration for tests and smoke runs.
learner:
  episodes: 1500
demos:
  n: 10
rollout:
  n: 2000
irl:
  iterations: 60
