# MAP IRL on the kept demonstrations (Ramachandran & Amir 2007, a Gaussian prior): the prior is
# centred on the reward recovered from the optimal policy's own rollouts, and its pull falls
# with the number of kept demonstrations (docs/method.md).
defaults:
  - /schema/relearn/prior@_here_
  - _self_
name: prior
strength: 0.3         # prior precision: the penalty per demonstration is strength / kept demonstrations
prior_rollouts: 200   # optimal rollouts the prior's reward is recovered from
