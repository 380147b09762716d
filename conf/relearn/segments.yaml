# Segment filtering (thesis §7.1, "we learn from parts of the policy that lie within the risk
# bounds and remove parts that are outside of it"): every demonstration is cut at its first
# step into a risky state, one from which even the best continuation, given the return so far,
# ends inside the bounds with a probability below min_in_bounds; Boltzmann-rational IRL is
# fitted on the kept prefixes (its likelihood is a product over the demonstrated steps) and
# the policy maximises that reward while ending outside the bounds no more often than the
# reference: an acceptable user policy, else the optimal policy (docs/method.md, "Re-learning
# methods" and "Bounded planning"). On highway, which has no model, a state is risky where the
# optimal planner's lookahead finds no first action crash-free in a share min_in_bounds of its
# samples, the choice model is fitted on the kept prefixes and its user policy re-learned.
defaults:
  - /schema/relearn/segments@_here_
  - _self_
name: segments
min_in_bounds: null   # null: risk.acceptable
samples: null         # highway: lookahead noise samples per candidate in judging a state (null: 8)
