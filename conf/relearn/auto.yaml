# The method's default, resolved from the task (tiebreak/pipeline/defaults.py; docs/method.md
# "Defaults"): ties where the task implements it, else filter.
defaults:
  - /schema/relearn/auto@_here_
  - _self_
name: auto
