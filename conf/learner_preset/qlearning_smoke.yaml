# @package _global_
# scale=smoke with learner=qlearning.
learner:
  episodes: 1500
