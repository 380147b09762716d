# @package _global_
# A small, fast configuration for tests and smoke runs.
demos:
  n: 10
rollout:
  n: 2000
irl:
  iterations: 60
