# @package _global_
# scale=smoke with learner=planner (highway): a shallow, single-sample lookahead.
learner:
  depth: 2
  samples: 1
