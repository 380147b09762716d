# The method's default, resolved from the task (tiebreak/pipeline/defaults.py; docs/method.md
# "Defaults"): value_iteration where the task's model is known, else the task's own learner.
defaults:
  - /schema/learner/auto@_here_
  - _self_
name: auto
