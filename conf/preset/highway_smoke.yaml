# @package _global_
# scale=smoke on env=highway: a run of well under a minute on 2 cores.
demos:
  n: 4
rollout:
  n: 12
learner:
  eval_episodes: 6
irl:
  iterations: 200
  background_per_policy: 3
risk:
  sequential: true
  batch: 6
