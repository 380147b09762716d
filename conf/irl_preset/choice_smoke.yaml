# @package _global_
# scale=smoke with irl=choice (highway): a short fit.
irl:
  iterations: 200
