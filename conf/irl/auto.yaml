# The method's default, resolved from the task (tiebreak/pipeline/defaults.py; docs/method.md
# "Defaults"): boltzmann where the task's model is known, else sampled.
defaults:
  - /schema/irl/auto@_here_
  - _self_
name: auto
