# @package _global_
# scale=smoke on env=highway: a run of well under a minute on 2 cores.
demos:
  n: 4
rollout:
  n: 12
learner:
  eval_episodes: 6
risk:
  sequential: true
  batch: 6
