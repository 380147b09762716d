# The thesis's definition of a preference, enforced (tabular tasks): the recovered reward of
# all demonstrations only breaks ties among actions whose true-reward value is within epsilon
# of the best; the expected true return falls by at most horizon x the slack (docs/method.md).
name: tiebreak
epsilon: 0.5      # per decision, true-reward units (grid tasks: thesis grid step costs of 0.3)
