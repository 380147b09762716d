# Lookahead on simulator copies (highway): every first action, then `depth` IDLE decisions.
# Depth 5 with top-2 resampling is the shallowest setting whose optimal policy stays under the
# collision target (docs/results.md, "Optimal policy quality").
defaults:
  - /schema/learner/planner@_here_
  - _self_
name: planner
gamma: 1.0
depth: 5                 # decisions simulated after the first one
samples: 2               # noise samples per first action (at most)
resample_top: 2          # the second sample goes only to the 2 best actions (0: to all)
prune: [-60.0, 100.0]    # m behind/ahead of the ego kept in the copies
eval_episodes: 200       # seeded evaluation episodes (mean return, collision rate)
