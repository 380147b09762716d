# Lookahead on simulator copies (highway): every first action, then `depth` IDLE decisions.
name: planner
gamma: 1.0
depth: 3
prune: [-60.0, 100.0]    # m behind/ahead of the ego kept in the copies
eval_episodes: 200       # seeded evaluation episodes (mean return, collision rate)
