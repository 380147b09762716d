# The thesis's definition of a preference, enforced (tabular tasks): the recovered reward of
# all demonstrations only breaks ties among actions whose true-reward value is within epsilon
# of the best; the expected true return falls by at most horizon x the slack (docs/method.md).
defaults:
  - /schema/relearn/ties@_here_
  - _self_
name: ties
epsilon: null     # per decision; null: the task kind's (grid tasks: 0.5 thesis grid step costs of
                  # 0.3, scaled with the map's step cost; highway: 1.0 lookahead units)
