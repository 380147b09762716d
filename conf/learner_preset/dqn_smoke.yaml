# @package _global_
# scale=smoke with learner=dqn (highway).
learner:
  timesteps: 600
  learning_starts: 100
