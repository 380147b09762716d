# Segment filtering (thesis §7.1, "remove parts that are outside of it"): of every
# demonstration, the decisions the tie-break rule allows (an action whose true-reward value is
# at most epsilon below the best) are kept as evidence and the risky ones dropped;
# Boltzmann-rational IRL is fitted on the kept steps (its likelihood is a product over the
# demonstrated steps) and the tie-break planner plans for that reward (docs/method.md,
# "Re-learning methods").
defaults:
  - /schema/relearn/segments@_here_
  - _self_
name: segments
epsilon: null     # per decision, as relearn=ties's; null: the task kind's
