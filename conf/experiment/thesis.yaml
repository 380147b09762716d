# @package _global_
# The thesis's own choices (Tripathi 2023): tabular Q-learning checked against value iteration,
# linear MaxEnt IRL, and filtering then re-learning by IRL as the remedy; on highway the
# lookahead planner and sample-based MaxEnt IRL. `tiebreak run +experiment=thesis` (the grid's
# three cases) and `tiebreak run +experiment=thesis env=highway` (the driving cases).
profile: thesis
