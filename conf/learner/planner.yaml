# Lookahead on simulator copies (highway): every first action, then `depth` IDLE decisions.
# Collisions of the optimal policy, 300 seeded episodes (README): depth 3 with 2 samples to all
# actions 5.7 %; depth 4, top-2 resampling 2.0 %; depth 5, top-2 resampling (default) 1.7 %.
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
