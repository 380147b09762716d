# The method's default, resolved from the task (tiebreak/pipeline/defaults.py; docs/method.md
# "Defaults"): tiebreak where the task implements it, else filter.
name: auto
