# Lookahead on simulator copies (highway): every first action, then `depth` IDLE decisions.
name: planner
gamma: 1.0
depth: 3
samples: 2               # noise samples averaged per first action (1: 2x faster, ~7 % crashes)
prune: [-60.0, 100.0]    # m behind/ahead of the ego kept in the copies
eval_episodes: 200       # seeded evaluation episodes (mean return, collision rate)
